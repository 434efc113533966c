//! Campaigns end to end through `sim-backend campaign`: a 20-run version of the shipped
//! robustness campaign, its report and repro commands, an interrupted campaign resumed, a
//! refused sampled value and a tiny gain sweep.

use sim_backend::campaign::{Plan, Setting};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_sim-backend")
}

/// The shipped robustness campaign cut to `runs` runs, written into `dir` (its scenario
/// path made absolute).
fn robustness(dir: &Path, runs: u32) -> PathBuf {
    let shipped = repo().join("configs/campaigns/floor-deploy-2-robustness.toml");
    let text = std::fs::read_to_string(&shipped).expect("shipped campaign");
    let scenarios = repo().join("configs/scenarios/");
    let text = text
        .replace("runs = 200", &format!("runs = {runs}"))
        .replace(
            "scenario = \"../scenarios/",
            &format!("scenario = \"{}", scenarios.display()),
        );
    assert!(text.contains(&format!("runs = {runs}")));
    let path = dir.join("robustness-ci.toml");
    std::fs::write(&path, text).expect("write campaign");
    path
}

fn run_campaign(file: &Path, out: &Path) -> std::process::Output {
    Command::new(bin())
        .args(["campaign", "run"])
        .arg(file)
        .arg("--out")
        .arg(out)
        .args(["--jobs", "2", "--quiet"])
        .env("TESTBED_LOG", "off")
        .output()
        .expect("sim-backend runs")
}

/// One uninterrupted 20-run campaign, shared by the tests that compare with it.
struct Reference {
    _dir: tempfile::TempDir,
    file: PathBuf,
    out: PathBuf,
    table: String,
}

fn reference() -> &'static Reference {
    static REF: OnceLock<Reference> = OnceLock::new();
    REF.get_or_init(|| {
        let dir = tempfile::tempdir().expect("temp dir");
        let file = robustness(dir.path(), 20);
        let out = dir.path().join("out");
        let o = run_campaign(&file, &out);
        assert!(
            o.status.success(),
            "campaign run failed: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let table = std::fs::read_to_string(out.join("runs.csv")).expect("runs.csv");
        Reference {
            _dir: dir,
            file,
            out,
            table,
        }
    })
}

#[test]
fn the_20_run_robustness_campaign_runs_and_writes_its_report() {
    let r = reference();
    let lines: Vec<&str> = r.table.lines().collect();
    assert_eq!(lines.len(), 21, "header and 20 rows:\n{}", r.table);
    assert!(lines[0].starts_with("run,scenario_seed,rig.plant.floor_tilt_mrad[0]"));
    for (k, line) in lines[1..].iter().enumerate() {
        assert!(
            line.starts_with(&format!("{k},")),
            "rows sorted by run: {line}"
        );
    }
    // Wall time is kept apart from the table.
    assert!(!lines[0].contains("wall"));
    let walls = std::fs::read_to_string(r.out.join("wall_times.csv")).expect("wall times");
    assert_eq!(walls.lines().count(), 21);
    let report = std::fs::read_to_string(r.out.join("report.md")).expect("report");
    assert!(report.contains("**Pass rate: "), "{report}");
    assert!(report.contains("## Sensitivities"), "{report}");
    assert!(report.contains("sim-backend campaign repro"), "{report}");
    for png in [
        "hist_pos_err_rms_m.png",
        "scatter_pos_err_rms_m.png",
        "hist_tension_err_rms_N.png",
    ] {
        assert!(r.out.join("plots").join(png).is_file(), "{png}");
    }
    // The varied values are in the table as drawn: each thrust's factor within 15 % of 1.
    let header: Vec<&str> = lines[0].split(',').collect();
    let col = header
        .iter()
        .position(|h| *h == "rig.thrusters[3].thrust_n")
        .expect("thrust column");
    let mut spread = (f64::INFINITY, f64::NEG_INFINITY);
    for line in &lines[1..] {
        let v: f64 = line
            .split(',')
            .nth(col)
            .expect("cell")
            .parse()
            .expect("number");
        assert!((0.85..=1.15).contains(&v), "{v}");
        spread = (spread.0.min(v), spread.1.max(v));
    }
    assert!(spread.1 - spread.0 > 0.05, "thrust not varied: {spread:?}");
}

#[test]
fn a_run_named_in_the_report_reproduces_its_row_exactly() {
    let r = reference();
    let report = std::fs::read_to_string(r.out.join("report.md")).expect("report");
    // The first worst run's command, as the report gives it.
    let command = report
        .lines()
        .find_map(|l| {
            let l = l.trim().trim_matches('`');
            l.starts_with("sim-backend campaign repro")
                .then(|| l.to_string())
        })
        .expect("a repro command in the report");
    let args: Vec<&str> = command.split_whitespace().skip(1).collect();
    let o = Command::new(bin())
        .args(&args)
        .env("TESTBED_LOG", "off")
        .output()
        .expect("repro runs");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{command}: {stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout.contains("identical to the row in runs.csv"),
        "{stdout}"
    );
    let run: u64 = args[args.iter().position(|a| *a == "--run").expect("--run") + 1]
        .parse()
        .expect("run index");
    let row = stdout.lines().nth(1).expect("row");
    let recorded = r
        .table
        .lines()
        .find(|l| l.starts_with(&format!("{run},")))
        .expect("recorded row");
    assert_eq!(row, recorded);
}

#[test]
fn an_interrupted_campaign_resumes_to_the_same_table() {
    let r = reference();
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("out");
    let part = out.join("rows").join("local.csv");
    let child = Command::new(bin())
        .args(["campaign", "run"])
        .arg(&r.file)
        .arg("--out")
        .arg(&out)
        .args(["--jobs", "2", "--quiet"])
        .env("TESTBED_LOG", "off")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("campaign starts");
    // SIGINT about halfway.
    let started = Instant::now();
    loop {
        let rows = std::fs::read_to_string(&part).map_or(0, |t| t.lines().count());
        if rows >= 8 {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(300),
            "no rows appeared"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .expect("SIGINT");
    let o = child.wait_with_output().expect("campaign ends");
    assert!(!o.status.success(), "an interrupted campaign reports it");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("interrupted after"), "{stderr}");
    assert!(
        !out.join("runs.csv").exists(),
        "no table before every run is done"
    );
    let text = std::fs::read_to_string(&part).expect("part file");
    let done = text.lines().count();
    assert!(done < 20, "stopped before the end: {done} rows");
    assert!(text.ends_with('\n'), "no half-written row");
    let o = run_campaign(&r.file, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The finished runs were not flown again.
    let after = std::fs::read_to_string(&part).expect("part file");
    assert_eq!(after.lines().count(), 20, "each run flown once:\n{after}");
    let table = std::fs::read_to_string(out.join("runs.csv")).expect("runs.csv");
    assert_eq!(
        table, r.table,
        "resumed table differs from the uninterrupted one"
    );
}

#[test]
fn an_invalid_sampled_value_is_refused_with_a_clear_error() {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("bad.toml");
    std::fs::write(
        &file,
        format!(
            "name = \"bad\"\nscenario = \"{}\"\nruns = 2\nseed = 1\n\
             [[variations]]\nkey = \"rig.body.mass_kg\"\ndist = \"uniform\"\nlow = -2.0\nhigh = -1.0\n\
             [[figures]]\nname = \"pos\"\npath = \"formation.pos_err_rms_m\"\n",
            repo().join("configs/scenarios/floor-deploy-2.toml").display()
        ),
    )
    .expect("write");
    let plan = Plan::load(&file).expect("campaign loads");
    let spec = plan.spec(1);
    let row = plan.fly(&spec, &[]);
    let error = row.error.clone().expect("refused");
    assert!(error.contains("mass_kg"), "{error}");
    assert!(error.contains("rig.toml"), "{error}");
    let line = plan.line(&row);
    assert!(line.ends_with(&format!(
        "false,\"{}\"",
        error.replace('"', "'").replace('\n', "; ")
    )));
    // A key that names nothing is refused when the campaign loads.
    std::fs::write(
        &file,
        format!(
            "name = \"bad\"\nscenario = \"{}\"\nruns = 2\nseed = 1\n\
             [[variations]]\nkey = \"rig.body.mass\"\ndist = \"fixed\"\napply = \"scale\"\nvalue = 2.0\n\
             [[figures]]\nname = \"pos\"\npath = \"formation.pos_err_rms_m\"\n",
            repo().join("configs/scenarios/floor-deploy-2.toml").display()
        ),
    )
    .expect("write");
    let plan = Plan::load(&file).expect("loads: the key is applied per run");
    let row = plan.fly(&plan.spec(0), &[]);
    assert!(
        row.error.as_deref().is_some_and(|e| e.contains("mass")),
        "{row:?}"
    );
}

#[test]
fn each_run_draws_from_the_campaign_seed_and_its_index_alone() {
    let dir = tempfile::tempdir().expect("temp dir");
    let plan = Plan::load(&robustness(dir.path(), 20)).expect("loads");
    let a: Vec<_> = (0..20).map(|k| plan.spec(k)).collect();
    let b: Vec<_> = (0..20).rev().map(|k| plan.spec(k)).collect();
    for (x, y) in a.iter().zip(b.iter().rev()) {
        assert_eq!(x, y);
    }
    assert_ne!(a[0].scenario_seed, a[1].scenario_seed);
    assert_ne!(a[0].settings[0].value, a[1].settings[0].value);
    // 2 floor-tilt, 8 x 3 thruster, 2 camera, 1 bound and 3 x 2 start-pose columns.
    assert_eq!(plan.column_names().len(), 2 + 24 + 2 + 1 + 6);
    let _: &[Setting] = &a[0].settings;
}

#[test]
fn a_tiny_gain_sweep_runs_and_writes_its_fragment() {
    let dir = tempfile::tempdir().expect("temp dir");
    let shipped = repo().join("configs/campaigns/floor-deploy-2-sweep.toml");
    let text = std::fs::read_to_string(&shipped)
        .expect("sweep campaign")
        .replace("runs = 3", "runs = 2")
        .replace("max_evaluations = 45", "max_evaluations = 2")
        .replace("fresh_runs = 8", "fresh_runs = 2")
        .replace(
            "scenario = \"../scenarios/",
            &format!(
                "scenario = \"{}",
                repo().join("configs/scenarios/").display()
            ),
        );
    let file = dir.path().join("sweep.toml");
    std::fs::write(&file, text).expect("write");
    let out = dir.path().join("out");
    let o = Command::new(bin())
        .args(["campaign", "sweep"])
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .args(["--jobs", "2", "--quiet"])
        .env("TESTBED_LOG", "off")
        .output()
        .expect("sweep runs");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("2 candidates"), "{stdout}");
    let csv = std::fs::read_to_string(out.join("sweep.csv")).expect("sweep.csv");
    assert_eq!(csv.lines().count(), 3, "{csv}");
    let md = std::fs::read_to_string(out.join("sweep.md")).expect("sweep.md");
    assert!(md.contains("| `pos_err_rms_m` |"), "{md}");
    // The fragment is TOML the gains file takes, and the whole file with it loads.
    let fragment = std::fs::read_to_string(out.join("best-gains.toml")).expect("fragment");
    let parsed: toml::Table = fragment.parse().expect("fragment is TOML");
    assert!(
        parsed["formation"].get("k_theta_n_per_rad").is_some(),
        "{fragment}"
    );
    let gains = out.join("gains.toml");
    testbed_config::load_gains(&gains).expect("the gains file with the best values loads");
    assert!(
        std::fs::read_to_string(&gains)
            .expect("gains")
            .contains("# Eq. 37 K_theta"),
        "comments kept"
    );
}
