//! Gain sweeps: a campaign's runs flown for each candidate set of gains, scored by a weighted
//! sum of figures with the figures' bounds as penalties. Candidates come from a grid or from
//! a Nelder-Mead simplex in the logarithm of the gains (so a gain moves by factors, and stays
//! positive), kept inside the bounds. The best candidate and the file's own gains are then
//! flown on fresh seeds, runs the sweep never tuned on, so that luck on a seed is not taken
//! for quality.

use super::{CampaignError, Execution, Plan, Row, Setting, fly_many, io_error};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use testbed_config::Document;
use testbed_config::campaign::{SweepMethod, parse_key};

/// The first run index of the fresh seeds: far above any campaign's own runs.
pub const FRESH_BASE: u64 = 1 << 40;

/// The Nelder-Mead simplex method, minimising `f` from `x0` with the first simplex stepped
/// by `step` along each axis. Stops after `max_evals` evaluations or when the simplex's
/// values span less than `tol`. Returns the best point and its value.
pub fn nelder_mead(
    f: &mut dyn FnMut(&[f64]) -> f64,
    x0: &[f64],
    step: &[f64],
    max_evals: usize,
    tol: f64,
) -> (Vec<f64>, f64) {
    let n = x0.len();
    let mut evals = 0usize;
    let mut eval = |x: &[f64], evals: &mut usize| {
        *evals += 1;
        let v = f(x);
        if v.is_nan() { f64::INFINITY } else { v }
    };
    let mut simplex: Vec<(Vec<f64>, f64)> = Vec::with_capacity(n + 1);
    let v0 = eval(x0, &mut evals);
    simplex.push((x0.to_vec(), v0));
    for i in 0..n {
        if evals >= max_evals {
            break;
        }
        let mut x = x0.to_vec();
        x[i] += step[i];
        let v = eval(&x, &mut evals);
        simplex.push((x, v));
    }
    if simplex.len() < n + 1 {
        simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
        let (x, v) = simplex.swap_remove(0);
        return (x, v);
    }
    let (alpha, gamma, rho, sigma) = (1.0, 2.0, 0.5, 0.5);
    while evals < max_evals {
        simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
        if simplex[n].1 - simplex[0].1 < tol {
            break;
        }
        let mut centroid = vec![0.0; n];
        for (x, _) in &simplex[..n] {
            for (c, xi) in centroid.iter_mut().zip(x) {
                *c += xi / n as f64;
            }
        }
        let towards = |t: f64, worst: &[f64]| -> Vec<f64> {
            centroid
                .iter()
                .zip(worst)
                .map(|(c, w)| c + t * (w - c))
                .collect()
        };
        let worst = simplex[n].0.clone();
        let xr = towards(-alpha, &worst);
        let fr = eval(&xr, &mut evals);
        if fr < simplex[0].1 {
            if evals >= max_evals {
                simplex[n] = (xr, fr);
                break;
            }
            let xe = towards(-gamma, &worst);
            let fe = eval(&xe, &mut evals);
            simplex[n] = if fe < fr { (xe, fe) } else { (xr, fr) };
        } else if fr < simplex[n - 1].1 {
            simplex[n] = (xr, fr);
        } else {
            if evals >= max_evals {
                break;
            }
            // Contract: outside if the reflection beat the worst, else inside.
            let (xc, fc) = if fr < simplex[n].1 {
                let xc = towards(-rho, &worst);
                let fc = eval(&xc, &mut evals);
                (xc, fc)
            } else {
                let xc = towards(rho, &worst);
                let fc = eval(&xc, &mut evals);
                (xc, fc)
            };
            if fc < simplex[n].1.min(fr) {
                simplex[n] = (xc, fc);
            } else {
                // Shrink towards the best.
                let best = simplex[0].0.clone();
                for vertex in simplex.iter_mut().skip(1) {
                    if evals >= max_evals {
                        break;
                    }
                    let x: Vec<f64> = best
                        .iter()
                        .zip(&vertex.0)
                        .map(|(b, xi)| b + sigma * (xi - b))
                        .collect();
                    let v = eval(&x, &mut evals);
                    *vertex = (x, v);
                }
            }
        }
    }
    simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
    let (x, v) = simplex.swap_remove(0);
    (x, v)
}

/// `x` to 4 significant digits: gains as a person would write them.
fn round4(x: f64) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let e = 10f64.powi(3 - x.abs().log10().floor() as i32);
    (x * e).round() / e
}

/// One evaluated candidate.
#[derive(Clone, Debug)]
pub struct Candidate {
    /// The gains, in parameter order.
    pub gains: Vec<f64>,
    /// Its objective over the tuning runs.
    pub objective: f64,
    /// Each figure's mean over the runs (None: no run had it).
    pub means: Vec<Option<f64>>,
}

/// What a sweep found.
#[derive(Clone, Debug)]
pub struct SweepResult {
    /// Every candidate, in the order evaluated.
    pub candidates: Vec<Candidate>,
    /// The best candidate's index.
    pub best: usize,
    /// The best gains on the fresh seeds.
    pub best_fresh: Candidate,
    /// The file's own gains on the same fresh seeds.
    pub base_fresh: Candidate,
    /// Files written.
    pub files: Vec<PathBuf>,
}

/// The objective of a set of rows: the weighted figure means plus the bounds' penalty.
pub fn objective(plan: &Plan, rows: &[Row]) -> (f64, Vec<Option<f64>>) {
    let c = plan.campaign();
    let Some(sweep) = &c.sweep else {
        return (f64::INFINITY, Vec::new());
    };
    let means: Vec<Option<f64>> = (0..c.figures.len())
        .map(|j| {
            let v: Vec<f64> = rows.iter().filter_map(|r| r.figures[j]).collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        })
        .collect();
    if rows.is_empty() || rows.iter().any(|r| r.error.is_some()) {
        return (f64::INFINITY, means);
    }
    let mut total = 0.0;
    for t in &sweep.objective {
        let Some(j) = c.figures.iter().position(|f| f.name == t.figure) else {
            continue;
        };
        match means[j] {
            Some(m) => total += t.weight * m,
            None => return (f64::INFINITY, means),
        }
    }
    let mut excess = 0.0;
    for r in rows {
        for (f, v) in c.figures.iter().zip(&r.figures) {
            if let Some(v) = v {
                // Relative to the bound; a zero bound (a count) by the count itself.
                let scale = |m: f64| if m == 0.0 { 1.0 } else { m.abs() };
                if let Some(m) = f.max {
                    excess += ((v - m) / scale(m)).max(0.0);
                }
                if let Some(m) = f.min {
                    excess += ((m - v) / scale(m)).max(0.0);
                }
            }
        }
    }
    total += sweep.penalty * excess / rows.len() as f64;
    (total, means)
}

fn settings(plan: &Plan, gains: &[f64]) -> Vec<Setting> {
    let Some(sweep) = &plan.campaign().sweep else {
        return Vec::new();
    };
    sweep
        .parameters
        .iter()
        .zip(gains)
        .filter_map(|(p, g)| {
            let (doc, steps) = parse_key(&p.key).ok()?;
            Some(Setting {
                doc,
                steps,
                apply: testbed_config::campaign::Apply::Set,
                value: *g,
            })
        })
        .collect()
}

/// Fly runs `indices` with `gains` (None: the file's gains) and score them.
fn evaluate(
    plan: &Plan,
    gains: Option<&[f64]>,
    indices: &[u64],
    exec: &Execution<'_>,
) -> Result<Candidate, CampaignError> {
    let extra = gains.map(|g| settings(plan, g)).unwrap_or_default();
    let rows = fly_many(plan, indices, &extra, exec, &mut |_| Ok(()))?;
    if rows.len() < indices.len() {
        return Err(CampaignError::Interrupted {
            done: rows.len() as u64,
            runs: indices.len() as u64,
        });
    }
    let (objective, means) = objective(plan, &rows);
    Ok(Candidate {
        gains: gains.map(<[f64]>::to_vec).unwrap_or_default(),
        objective,
        means,
    })
}

/// The file's value of each swept gain.
fn file_gains(plan: &Plan) -> Result<Vec<f64>, CampaignError> {
    let Some(sweep) = &plan.campaign().sweep else {
        return Ok(Vec::new());
    };
    let table: toml::Table = plan.base.sources[2]
        .text
        .parse()
        .map_err(|e: toml::de::Error| CampaignError::Sweep(e.to_string()))?;
    sweep
        .parameters
        .iter()
        .map(|p| {
            let (doc, steps) = parse_key(&p.key).map_err(CampaignError::Slurm)?;
            debug_assert_eq!(doc, Document::Gains);
            let mut v = toml::Value::Table(table.clone());
            for s in &steps {
                v = match s {
                    testbed_config::campaign::Step::Key(k) => v.get(k).cloned(),
                    testbed_config::campaign::Step::Index(i) => v.get(*i).cloned(),
                    testbed_config::campaign::Step::Each => None,
                }
                .ok_or_else(|| CampaignError::Key {
                    file: plan.loaded.path.clone(),
                    index: 0,
                    key: p.key.clone(),
                    reason: "not in the gains file".into(),
                })?;
            }
            v.as_float()
                .or_else(|| v.as_integer().map(|i| i as f64))
                .ok_or_else(|| CampaignError::Key {
                    file: plan.loaded.path.clone(),
                    index: 0,
                    key: p.key.clone(),
                    reason: "not a number".into(),
                })
        })
        .collect()
}

/// Run the campaign's sweep, writing `sweep.csv`, `sweep.md` and `best-gains.toml` into
/// `out`.
pub fn run_sweep(
    plan: &Plan,
    out: &Path,
    exec: &Execution<'_>,
) -> Result<SweepResult, CampaignError> {
    let c = plan.campaign();
    let Some(sweep) = &c.sweep else {
        return Err(CampaignError::Sweep(format!(
            "{} has no [sweep]",
            plan.loaded.path.display()
        )));
    };
    std::fs::create_dir_all(out).map_err(io_error(out))?;
    let tuning: Vec<u64> = (0..u64::from(c.runs)).collect();
    let lows: Vec<f64> = sweep.parameters.iter().map(|p| p.low).collect();
    let highs: Vec<f64> = sweep.parameters.iter().map(|p| p.high).collect();
    let mut candidates: Vec<Candidate> = Vec::new();
    let mut failure: Option<CampaignError> = None;
    let csv_path = out.join("sweep.csv");
    let mut csv = String::from("candidate,objective");
    for p in &sweep.parameters {
        let _ = write!(csv, ",{}", p.key);
    }
    for f in &c.figures {
        let _ = write!(csv, ",mean_{}", f.name);
    }
    csv.push('\n');
    let budget = sweep.max_evaluations as usize;
    exec.bar.set_length((budget * tuning.len()) as u64);
    let mut score = |gains: &[f64], candidates: &mut Vec<Candidate>| -> f64 {
        if failure.is_some() {
            return f64::INFINITY;
        }
        match evaluate(plan, Some(gains), &tuning, exec) {
            Ok(cand) => {
                let v = cand.objective;
                exec.bar
                    .set_message(format!("candidate {} objective {v:.4}", candidates.len()));
                candidates.push(cand);
                v
            }
            Err(e) => {
                failure = Some(e);
                f64::INFINITY
            }
        }
    };
    match sweep.method {
        SweepMethod::Grid => {
            let grids: Vec<Vec<f64>> = sweep
                .parameters
                .iter()
                .map(|p| p.grid.clone().unwrap_or_default())
                .collect();
            let total: usize = grids.iter().map(Vec::len).product();
            exec.bar.set_length((total * tuning.len()) as u64);
            for k in 0..total {
                let mut rest = k;
                let point: Vec<f64> = grids
                    .iter()
                    .map(|g| {
                        let v = g[rest % g.len()];
                        rest /= g.len();
                        v
                    })
                    .collect();
                score(&point, &mut candidates);
            }
        }
        SweepMethod::NelderMead => {
            let x0: Vec<f64> = sweep
                .parameters
                .iter()
                .map(|p| p.start.unwrap_or(p.low).ln())
                .collect();
            let step: Vec<f64> = vec![(1.0 + sweep.initial_step).ln(); x0.len()];
            let mut f = |x: &[f64]| {
                // Kept inside the bounds: a step beyond one lands on it.
                let gains: Vec<f64> = x
                    .iter()
                    .zip(lows.iter().zip(&highs))
                    .map(|(xi, (lo, hi))| round4(xi.exp()).clamp(*lo, *hi))
                    .collect();
                score(&gains, &mut candidates)
            };
            nelder_mead(&mut f, &x0, &step, budget, sweep.tolerance);
        }
    }
    if let Some(e) = failure {
        return Err(e);
    }
    for (k, cand) in candidates.iter().enumerate() {
        let _ = write!(csv, "{k},{}", super::number(cand.objective));
        for g in &cand.gains {
            let _ = write!(csv, ",{}", super::number(*g));
        }
        for m in &cand.means {
            let _ = write!(csv, ",{}", m.map(super::number).unwrap_or_default());
        }
        csv.push('\n');
    }
    std::fs::write(&csv_path, &csv).map_err(io_error(&csv_path))?;
    let best = candidates
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.objective.total_cmp(&b.1.objective))
        .map(|(k, _)| k)
        .unwrap_or(0);
    let best_gains = candidates
        .get(best)
        .map(|c| c.gains.clone())
        .unwrap_or_default();

    let fresh: Vec<u64> = (0..u64::from(sweep.fresh_runs))
        .map(|k| FRESH_BASE + k)
        .collect();
    exec.bar.set_message("fresh seeds");
    let best_fresh = evaluate(plan, Some(&best_gains), &fresh, exec)?;
    let base_fresh = evaluate(plan, None, &fresh, exec)?;
    let base_gains = file_gains(plan)?;

    // The fragment: the gains file with the best values put in, its comments kept.
    let fragment_path = out.join("best-gains.toml");
    let mut doc: toml_edit::DocumentMut = plan.base.sources[2]
        .text
        .parse()
        .map_err(|e: toml_edit::TomlError| CampaignError::Sweep(e.to_string()))?;
    let mut fragment = String::from(
        "# The sweep's best gains; put these values into the gains file (configs/gains.toml).\n",
    );
    for (p, g) in sweep.parameters.iter().zip(&best_gains) {
        let Some(path) = p.key.strip_prefix("gains.") else {
            continue;
        };
        let (table, key) = path.rsplit_once('.').unwrap_or(("", path));
        let mut item = doc.as_item_mut();
        for part in table.split('.').filter(|s| !s.is_empty()) {
            item = &mut item[part];
        }
        // The value replaced, its comment kept.
        match item[key].as_value_mut() {
            Some(v) => {
                let decor = v.decor().clone();
                *v = toml_edit::Value::from(*g);
                *v.decor_mut() = decor;
            }
            None => item[key] = toml_edit::value(*g),
        }
        let _ = writeln!(fragment, "# [{table}] {key} = {}", super::number(*g));
    }
    let gains_path = out.join("gains.toml");
    std::fs::write(&gains_path, doc.to_string()).map_err(io_error(&gains_path))?;
    let mut by_table: std::collections::BTreeMap<&str, Vec<(&str, f64)>> = Default::default();
    for (p, g) in sweep.parameters.iter().zip(&best_gains) {
        if let Some(path) = p.key.strip_prefix("gains.") {
            let (table, key) = path.rsplit_once('.').unwrap_or(("", path));
            by_table.entry(table).or_default().push((key, *g));
        }
    }
    let mut toml_fragment = String::new();
    for (table, keys) in &by_table {
        let _ = writeln!(toml_fragment, "[{table}]");
        for (k, g) in keys {
            let _ = writeln!(toml_fragment, "{k} = {}", super::number(*g));
        }
        toml_fragment.push('\n');
    }
    std::fs::write(&fragment_path, &toml_fragment).map_err(io_error(&fragment_path))?;

    let mut md = String::new();
    let _ = writeln!(md, "# Gain sweep `{}`\n", c.name);
    let _ = writeln!(
        md,
        "{:?} over {} gains, {} candidate(s) of {} tuning run(s) each (runs 0 .. {}), then the \
         best and the gains file's own on {} fresh run(s) (runs {FRESH_BASE} ..).\n",
        sweep.method,
        sweep.parameters.len(),
        candidates.len(),
        tuning.len(),
        tuning.len(),
        fresh.len()
    );
    let _ = writeln!(
        md,
        "| gain | start | bounds | gains file | best |\n|---|---|---|---|---|"
    );
    for (i, p) in sweep.parameters.iter().enumerate() {
        let _ = writeln!(
            md,
            "| `{}` | {} | {} .. {} | {} | {:.4} |",
            p.key,
            p.start.map_or("-".into(), super::number),
            p.low,
            p.high,
            base_gains.get(i).map_or("-".into(), |v| super::number(*v)),
            best_gains.get(i).copied().unwrap_or(f64::NAN)
        );
    }
    let _ = writeln!(
        md,
        "\nOn the fresh runs (mean over {} runs):\n\n| figure | gains file | best | best / file |\n|---|---|---|---|",
        fresh.len()
    );
    for (j, f) in c.figures.iter().enumerate() {
        let (a, b) = (base_fresh.means[j], best_fresh.means[j]);
        let _ = writeln!(
            md,
            "| `{}` | {} | {} | {} |",
            f.name,
            a.map_or("-".into(), |v| format!("{v:.5}")),
            b.map_or("-".into(), |v| format!("{v:.5}")),
            match (a, b) {
                (Some(a), Some(b)) if a != 0.0 => format!("{:.3}", b / a),
                _ => "-".into(),
            }
        );
    }
    let _ = writeln!(
        md,
        "\nObjective on the fresh runs: gains file {:.5}, best {:.5}.\n\n`best-gains.toml`:\n\n```toml\n{}```",
        base_fresh.objective, best_fresh.objective, toml_fragment
    );
    let md_path = out.join("sweep.md");
    std::fs::write(&md_path, &md).map_err(io_error(&md_path))?;
    Ok(SweepResult {
        candidates,
        best,
        best_fresh,
        base_fresh,
        files: vec![csv_path, md_path, fragment_path, gains_path],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nelder_mead_finds_a_quadratic_minimum() {
        let mut f = |x: &[f64]| (x[0] - 1.5).powi(2) + 3.0 * (x[1] + 0.5).powi(2);
        let (x, v) = nelder_mead(&mut f, &[0.0, 0.0], &[0.5, 0.5], 400, 1e-12);
        assert!(v < 1e-8, "{v}");
        assert!(
            (x[0] - 1.5).abs() < 1e-3 && (x[1] + 0.5).abs() < 1e-3,
            "{x:?}"
        );
    }

    #[test]
    fn nelder_mead_follows_rosenbrock_and_keeps_its_budget() {
        let mut n = 0;
        let mut f = |x: &[f64]| {
            n += 1;
            (1.0 - x[0]).powi(2) + 100.0 * (x[1] - x[0] * x[0]).powi(2)
        };
        let (x, v) = nelder_mead(&mut f, &[-1.2, 1.0], &[0.3, 0.3], 2000, 1e-14);
        assert!(v < 1e-6, "{v} at {x:?}");
        assert!(n <= 2000);
        let mut m = 0;
        let mut g = |x: &[f64]| {
            m += 1;
            x[0] * x[0]
        };
        nelder_mead(&mut g, &[3.0], &[1.0], 7, 0.0);
        assert!(m <= 7, "{m}");
    }
}
