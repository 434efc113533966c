//! The reel bench: the figures in process, and the same run over the pty link.

use sim_backend::reel::bench::{BenchTransport, ReelFigures, run_bench};
use std::path::Path;

fn loaded() -> testbed_config::LoadedScenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/reel-bench.toml");
    testbed_config::load_scenario(&path).expect("reel-bench.toml loads")
}

fn check_done_when(f: &ReelFigures) {
    assert!(f.step_overshoot_pct <= 10.0, "overshoot {f:?}");
    assert!(f.step_settle_s <= 0.5, "settling {f:?}");
    assert!(f.profile_rms_err_n <= 0.03, "profile {f:?}");
    assert!(f.min_inner_tension_n > 0.0, "inner tension {f:?}");
    assert!(
        f.slack_events >= 1,
        "the anchor jump must be detected as slack {f:?}"
    );
}

#[test]
fn in_process_bench_meets_the_figures() {
    let dir = tempfile::tempdir().expect("tempdir");
    let report = run_bench(
        &loaded(),
        BenchTransport::InProcess,
        dir.path(),
        &mut |_| {},
    )
    .expect("bench runs");
    let (_, f) = report.per_simulator[0];
    println!("{}", serde_json::to_string(&f).expect("json"));
    check_done_when(&f);
    assert_eq!(f.link_errors, 0);
    for p in &report.plots {
        assert!(std::fs::metadata(p).expect("plot written").len() > 1000);
    }
}

/// Within 10 % of the larger value, or within a floor that is small against each Done-when
/// limit (a relative match is meaningless for figures near zero).
fn matches(a: f64, b: f64, floor: f64) -> bool {
    (a - b).abs() <= (0.1 * a.abs().max(b.abs())).max(floor)
}

#[test]
fn pty_bench_matches_in_process() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scenario = loaded();
    let lockstep = run_bench(
        &scenario,
        BenchTransport::InProcess,
        dir.path(),
        &mut |_| {},
    )
    .expect("in-process bench")
    .per_simulator[0]
        .1;
    let served =
        run_bench(&scenario, BenchTransport::Pty, dir.path(), &mut |_| {}).expect("pty bench");
    let pty = served.per_simulator[0].1;
    println!(
        "in process {}",
        serde_json::to_string(&lockstep).expect("json")
    );
    println!("pty        {}", serde_json::to_string(&pty).expect("json"));
    println!("link       {:?}", served.link_stats);
    check_done_when(&pty);
    // A real-time run on a shared, loaded machine loses some requests to scheduling (each is
    // counted, retried within its period where time allows, and the loop carries on); more
    // than one in twenty periods would be a link problem.
    let periods = served.link_stats.expect("pty stats").periods;
    assert!(
        u64::from(pty.link_errors) * 20 <= periods,
        "link errors {}",
        pty.link_errors
    );
    assert_eq!(pty.slack_events, lockstep.slack_events);
    // Floors: 1 %-point of overshoot (limit 10), two loop periods of settling (limit 0.5 s),
    // 3 mN RMS (limit 30 mN), 20 mN of inner tension.
    assert!(
        matches(pty.step_overshoot_pct, lockstep.step_overshoot_pct, 1.0),
        "overshoot"
    );
    assert!(
        matches(pty.step_settle_s, lockstep.step_settle_s, 0.02),
        "settling"
    );
    assert!(
        matches(pty.profile_rms_err_n, lockstep.profile_rms_err_n, 0.003),
        "profile"
    );
    assert!(
        matches(pty.min_inner_tension_n, lockstep.min_inner_tension_n, 0.02),
        "inner"
    );
    assert!(served.plots.iter().all(|p| p.exists()));
}

#[test]
fn lockstep_bench_is_deterministic() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scenario = loaded();
    let a = run_bench(
        &scenario,
        BenchTransport::InProcess,
        dir.path(),
        &mut |_| {},
    )
    .expect("run");
    let b = run_bench(
        &scenario,
        BenchTransport::InProcess,
        dir.path(),
        &mut |_| {},
    )
    .expect("run");
    assert_eq!(a.truth.len(), b.truth.len());
    assert!(a.truth == b.truth, "same seed, same run, bit for bit");
    let mut other = scenario.clone();
    other.scenario.seed += 1;
    let c = run_bench(&other, BenchTransport::InProcess, dir.path(), &mut |_| {}).expect("run");
    assert!(a.truth != c.truth, "the seed must reach the gauge noise");
}

#[test]
fn bench_refuses_a_scenario_without_a_reel_bench() {
    let mut scenario = loaded();
    scenario.scenario.reel_bench = None;
    let dir = tempfile::tempdir().expect("tempdir");
    let result = run_bench(
        &scenario,
        BenchTransport::InProcess,
        dir.path(),
        &mut |_| {},
    );
    assert!(result.is_err());
}
