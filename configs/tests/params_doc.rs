//! docs/parameters.md's table is the parameter table: every parameter's row, as the code has
//! it, is in the page (name, file, key, unit, range, what it does).

use testbed_config::params::PARAMS;

fn row(p: &testbed_config::params::ParamSpec) -> String {
    format!(
        "| `{}` | {} | `{}` | {} | {} .. {} | {} |",
        p.name,
        p.file.name(),
        p.key,
        p.unit,
        p.min,
        p.max,
        p.about
    )
}

#[test]
fn every_parameter_has_its_row_in_the_docs() {
    let page = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/parameters.md");
    let text = std::fs::read_to_string(&page).expect("docs/parameters.md");
    let missing: Vec<String> = PARAMS
        .iter()
        .map(row)
        .filter(|r| !text.contains(r.as_str()))
        .collect();
    if std::env::var_os("PRINT_PARAM_ROWS").is_some() {
        for p in PARAMS {
            println!("{}", row(p));
        }
    }
    assert!(
        missing.is_empty(),
        "rows missing or out of date in docs/parameters.md:\n{}",
        missing.join("\n")
    );
}
