//! Print the tuner's screen, drawn against the in-memory simulator after two position step
//! tests, as plain text: `cargo run -p ground-station --example tune_screen [WIDTH HEIGHT]`.

use ground_station::tune::fake::FakeLink;
use ground_station::tune::ui::render_text;
use ground_station::tune::{App, Key};

fn main() {
    let mut args = std::env::args().skip(1).map(|a| a.parse::<u16>().ok());
    let width = args.next().flatten().unwrap_or(120);
    let height = args.next().flatten().unwrap_or(40);
    let mut link = FakeLink::new();
    let mut app = App::new(&mut link, 30.0);
    let press = |app: &mut App, link: &mut FakeLink, keys: &str| {
        for c in keys.chars() {
            let key = if c == '\n' { Key::Enter } else { Key::Char(c) };
            app.handle_key(key, link);
        }
    };
    press(&mut app, &mut link, "s");
    for _ in 0..170 {
        app.pump(&mut link);
    }
    // Raise POS_KD (third row) and step again.
    app.handle_key(Key::Down, &mut link);
    app.handle_key(Key::Down, &mut link);
    press(&mut app, &mut link, "2.5\ns");
    for _ in 0..200 {
        app.pump(&mut link);
    }
    println!("{}", render_text(&app, width, height));
}
