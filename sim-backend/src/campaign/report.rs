//! A campaign's report: `report.md` with the pass rate, each figure's distribution, the
//! worst runs with their repro commands and the rank correlations of each figure with each
//! varied value; PNG histograms and scatter plots under `plots/`.

use super::{CampaignError, Plan};
use plot_kit::{Boxes, Chart, Figure, Line, colours};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What the report found.
#[derive(Debug, Clone)]
pub struct Report {
    /// Runs in the table.
    pub runs: usize,
    /// Runs that passed every bound.
    pub passed: usize,
    /// Runs that could not be flown.
    pub errors: usize,
    /// The files written.
    pub files: Vec<PathBuf>,
}

/// The run table as columns: the varied values, the figures, pass and error per run.
struct Table {
    index: Vec<u64>,
    values: Vec<Vec<f64>>,
    figures: Vec<Vec<Option<f64>>>,
    pass: Vec<bool>,
    error: Vec<Option<String>>,
}

fn parse(plan: &Plan, text: &str) -> Table {
    let nv = plan.column_names().len();
    let nf = plan.campaign().figures.len();
    let ncols = 2 + nv + nf + 2;
    let mut t = Table {
        index: Vec::new(),
        values: vec![Vec::new(); nv],
        figures: vec![Vec::new(); nf],
        pass: Vec::new(),
        error: Vec::new(),
    };
    for line in text.lines().skip(1) {
        let cells: Vec<&str> = line.splitn(ncols, ',').collect();
        if cells.len() != ncols {
            continue;
        }
        t.index.push(cells[0].parse().unwrap_or(0));
        for j in 0..nv {
            t.values[j].push(cells[2 + j].parse().unwrap_or(f64::NAN));
        }
        for j in 0..nf {
            t.figures[j].push(cells[2 + nv + j].parse().ok());
        }
        t.pass.push(cells[2 + nv + nf] == "true");
        let e = cells[3 + nv + nf];
        t.error
            .push((!e.is_empty()).then(|| e.trim_matches('"').to_string()));
    }
    t
}

/// Ranks (1-based, ties averaged).
fn ranks(x: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..x.len()).collect();
    order.sort_by(|a, b| x[*a].total_cmp(&x[*b]));
    let mut r = vec![0.0; x.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && x[order[j + 1]] == x[order[i]] {
            j += 1;
        }
        let rank = 0.5 * ((i + 1) + (j + 1)) as f64;
        for k in &order[i..=j] {
            r[*k] = rank;
        }
        i = j + 1;
    }
    r
}

/// Spearman's rank correlation of the pairs with both values finite; None if fewer than 3
/// or either side is constant.
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    let (xs, ys): (Vec<f64>, Vec<f64>) = x
        .iter()
        .zip(y)
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .map(|(a, b)| (*a, *b))
        .unzip();
    if xs.len() < 3 {
        return None;
    }
    let (rx, ry) = (ranks(&xs), ranks(&ys));
    let n = rx.len() as f64;
    let (mx, my) = (rx.iter().sum::<f64>() / n, ry.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in rx.iter().zip(&ry) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    if sxx <= 0.0 || syy <= 0.0 {
        return None;
    }
    Some(sxy / (sxx * syy).sqrt())
}

/// The `q` quantile (0..1) of sorted values, linearly interpolated.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

fn g(v: f64) -> String {
    if !v.is_finite() {
        return "-".into();
    }
    format!("{v:.4e}")
}

/// How far over its bounds a run is: the largest relative excess over any bound (negative:
/// the smallest margin), for ranking the worst runs. A failed run is worst.
fn badness(plan: &Plan, t: &Table, r: usize) -> f64 {
    if t.error[r].is_some() {
        return f64::INFINITY;
    }
    let mut worst = f64::NEG_INFINITY;
    let mut bounded = false;
    for (j, f) in plan.campaign().figures.iter().enumerate() {
        let Some(v) = t.figures[j][r] else {
            continue;
        };
        if let Some(m) = f.max {
            bounded = true;
            worst = worst.max((v - m) / m.abs().max(1e-12));
        }
        if let Some(m) = f.min {
            bounded = true;
            worst = worst.max((m - v) / m.abs().max(1e-12));
        }
    }
    if bounded {
        worst
    } else {
        // No bounds: the first figure, largest worst.
        t.figures
            .first()
            .and_then(|f| f[r])
            .unwrap_or(f64::NEG_INFINITY)
    }
}

fn plot_err(e: impl std::fmt::Display) -> CampaignError {
    CampaignError::Plot(e.to_string())
}

/// Write `report.md` and the plots for the table `text` into `dir`.
pub fn write(plan: &Plan, dir: &Path, text: &str) -> Result<Report, CampaignError> {
    let t = parse(plan, text);
    let c = plan.campaign();
    let names = plan.column_names();
    let n = t.index.len();
    let passed = t.pass.iter().filter(|p| **p).count();
    let errors = t.error.iter().filter(|e| e.is_some()).count();
    let plots = dir.join("plots");
    std::fs::create_dir_all(&plots).map_err(super::io_error(&plots))?;
    let mut files = Vec::new();

    let mut md = String::new();
    let _ = writeln!(md, "# Campaign `{}`\n", c.name);
    if !c.description.is_empty() {
        let _ = writeln!(md, "{}\n", c.description.trim());
    }
    let _ = writeln!(
        md,
        "Campaign file `{}`, base scenario `{}`, {} runs, campaign seed {}{}.\n",
        plan.loaded.path.display(),
        plan.base.scenario.name,
        n,
        c.seed,
        if c.comparison_flight {
            ", with the comparison flight"
        } else {
            ""
        }
    );
    let _ = writeln!(
        md,
        "**Pass rate: {passed} of {n} runs ({:.1} %)**; {errors} run(s) could not be flown.\n",
        100.0 * passed as f64 / n.max(1) as f64
    );

    // Varied values.
    let _ = writeln!(md, "## Variations\n");
    let _ = writeln!(md, "| key | distribution | applied |\n|---|---|---|");
    for v in &c.variations {
        let d = match v.dist {
            testbed_config::campaign::Dist::Uniform => {
                format!(
                    "uniform {} .. {}",
                    v.low.unwrap_or(0.0),
                    v.high.unwrap_or(0.0)
                )
            }
            testbed_config::campaign::Dist::Normal => format!(
                "normal mean {} sd {}",
                v.mean.unwrap_or(0.0),
                v.std_dev.unwrap_or(0.0)
            ),
            testbed_config::campaign::Dist::Choice => format!("choice {:?}", v.values),
            testbed_config::campaign::Dist::Grid => format!("grid {:?}", v.values),
            testbed_config::campaign::Dist::Fixed => format!("fixed {}", v.value.unwrap_or(0.0)),
        };
        let _ = writeln!(md, "| `{}` | {d} | {:?} |", v.key, v.apply);
    }

    // Figures.
    let _ = writeln!(md, "\n## Figures\n");
    let _ = writeln!(
        md,
        "| figure | bound | min | 5 % | median | 95 % | max | mean | fails |\n|---|---|---|---|---|---|---|---|---|"
    );
    for (j, f) in c.figures.iter().enumerate() {
        let mut vals: Vec<f64> = t.figures[j].iter().flatten().copied().collect();
        vals.sort_by(f64::total_cmp);
        let bound = match (f.min, f.max) {
            (Some(lo), Some(hi)) => format!("{lo} .. {hi}"),
            (None, Some(hi)) => format!("<= {hi}"),
            (Some(lo), None) => format!(">= {lo}"),
            (None, None) => "-".into(),
        };
        let fails = t.figures[j]
            .iter()
            .filter(|v| match v {
                Some(v) => f.max.is_some_and(|m| *v > m) || f.min.is_some_and(|m| *v < m),
                None => f.max.is_some() || f.min.is_some(),
            })
            .count();
        let mean = vals.iter().sum::<f64>() / vals.len().max(1) as f64;
        let _ = writeln!(
            md,
            "| `{}` ({}) | {bound} | {} | {} | {} | {} | {} | {} | {fails} |",
            f.name,
            f.path,
            g(quantile(&vals, 0.0)),
            g(quantile(&vals, 0.05)),
            g(quantile(&vals, 0.5)),
            g(quantile(&vals, 0.95)),
            g(quantile(&vals, 1.0)),
            g(mean),
        );

        // Histogram.
        if let (Some(lo), Some(hi)) = (vals.first(), vals.last()) {
            let bins = 20usize;
            let (lo, hi) = if hi > lo {
                (*lo, *hi)
            } else {
                (lo - 0.5 * lo.abs().max(1e-9), hi + 0.5 * hi.abs().max(1e-9))
            };
            let w = (hi - lo) / bins as f64;
            let mut counts = vec![0u32; bins];
            for v in &vals {
                let b = (((v - lo) / w) as usize).min(bins - 1);
                counts[b] += 1;
            }
            let corners = counts
                .iter()
                .enumerate()
                .map(|(b, k)| {
                    let x0 = lo + b as f64 * w;
                    [(x0, 0.0), (x0 + w * 0.95, f64::from(*k))]
                })
                .collect();
            let mut chart = Chart::new(format!("{} over {} runs", f.name, vals.len()))
                .x_label(f.path.as_str())
                .y_label("runs")
                .boxes(Boxes {
                    colour: colours::SERIES[0],
                    corners,
                })
                .x_range(lo, hi.max(f.max.unwrap_or(hi)))
                .y_range(
                    0.0,
                    f64::from(counts.iter().copied().max().unwrap_or(1)) * 1.1,
                );
            if let Some(m) = f.max {
                chart = chart.vline(m, colours::SERIES[1]);
            }
            if let Some(m) = f.min {
                chart = chart.vline(m, colours::SERIES[1]);
            }
            let path = plots.join(format!("hist_{}.png", f.name));
            Figure::new((800, 500))
                .panel(chart)
                .draw(&path)
                .map_err(plot_err)?;
            files.push(path);
        }
    }

    // Sensitivities.
    let rho: Vec<Vec<Option<f64>>> = (0..c.figures.len())
        .map(|j| {
            let y: Vec<f64> = t.figures[j].iter().map(|v| v.unwrap_or(f64::NAN)).collect();
            (0..names.len())
                .map(|i| spearman(&t.values[i], &y))
                .collect()
        })
        .collect();
    if !names.is_empty() {
        let _ = writeln!(
            md,
            "\n## Sensitivities\n\nSpearman rank correlation of each figure with each varied value \
             (\"-\": constant). |rho| above about {:.2} is unlikely by chance over {n} runs (two \
             standard errors).\n",
            2.0 / ((n.max(2) - 1) as f64).sqrt()
        );
        let mut head = String::from("| varied value |");
        let mut rule = String::from("|---|");
        for f in &c.figures {
            let _ = write!(head, " `{}` |", f.name);
            rule.push_str("---|");
        }
        let _ = writeln!(md, "{head}\n{rule}");
        for (i, name) in names.iter().enumerate() {
            let mut line = format!("| `{name}` |");
            for r in &rho {
                let _ = write!(
                    line,
                    " {} |",
                    r[i].map_or("-".to_string(), |r| format!("{r:+.2}"))
                );
            }
            let _ = writeln!(md, "{line}");
        }

        // Scatter of each figure against each varied value (the 12 most correlated).
        for (j, f) in c.figures.iter().enumerate() {
            let mut order: Vec<usize> = (0..names.len()).collect();
            order.sort_by(|a, b| {
                let ra = rho[j][*a].map_or(-1.0, f64::abs);
                let rb = rho[j][*b].map_or(-1.0, f64::abs);
                rb.total_cmp(&ra)
            });
            order.truncate(12);
            let panels: Vec<Chart> = order
                .iter()
                .map(|i| {
                    let pts: Vec<(f64, f64)> = t.values[*i]
                        .iter()
                        .zip(&t.figures[j])
                        .filter_map(|(x, y)| y.map(|y| (*x, y)))
                        .collect();
                    Chart::new(format!(
                        "{} (rho {})",
                        names[*i],
                        rho[j][*i].map_or("-".into(), |r| format!("{r:+.2}"))
                    ))
                    .y_label(f.name.as_str())
                    .line(Line::unlabelled(colours::SERIES[0], pts).dots(1, 2))
                })
                .collect();
            if panels.is_empty() {
                continue;
            }
            let cols = panels.len().min(3);
            let rows = panels.len().div_ceil(cols);
            let path = plots.join(format!("scatter_{}.png", f.name));
            Figure::new((400 * cols as u32, 300 * rows as u32))
                .title(format!("{} against the varied values", f.name))
                .panels(panels)
                .columns(cols)
                .draw(&path)
                .map_err(plot_err)?;
            files.push(path);
        }
        if names.len() > 12 {
            let _ = writeln!(
                md,
                "\nThe scatter plots show the 12 varied values most correlated with each figure."
            );
        }
    }

    // Worst runs.
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|a, b| badness(plan, &t, *b).total_cmp(&badness(plan, &t, *a)));
    let _ = writeln!(
        md,
        "\n## Worst runs\n\nRanked by the largest relative excess over a bound (negative: the \
         smallest margin). Each repeats by itself with its command, which prints the row and \
         compares it with this table (`--out <dir>`).\n"
    );
    for r in order.iter().take(c.report_worst as usize) {
        let k = t.index[*r];
        let mut figs = Vec::new();
        for (j, f) in c.figures.iter().enumerate() {
            figs.push(format!(
                "{} = {}",
                f.name,
                t.figures[j][*r].map_or("-".into(), g)
            ));
        }
        let _ = writeln!(
            md,
            "- run {k} ({}): {}{}\n  `{} --out {}`",
            if t.pass[*r] { "pass" } else { "FAIL" },
            figs.join(", "),
            t.error[*r]
                .as_ref()
                .map_or(String::new(), |e| format!("; error: {e}")),
            plan.repro_command(k),
            dir.display()
        );
    }

    let _ = writeln!(md, "\n## Plots\n");
    for f in &files {
        if let Some(name) = f.file_name() {
            let name = name.to_string_lossy();
            let _ = writeln!(md, "![{name}](plots/{name})");
        }
    }
    let path = dir.join("report.md");
    std::fs::write(&path, md).map_err(super::io_error(&path))?;
    files.push(path);
    Ok(Report {
        runs: n,
        passed,
        errors,
        files,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_of_monotone_and_reversed() {
        let x = [1.0, 2.0, 3.0, 4.0, 5.0];
        let y = [1.0, 4.0, 9.0, 16.0, 25.0];
        assert!((spearman(&x, &y).unwrap_or(0.0) - 1.0).abs() < 1e-12);
        let z = [5.0, 3.0, 2.0, 1.0, 0.0];
        assert!((spearman(&x, &z).unwrap_or(0.0) + 1.0).abs() < 1e-12);
        assert_eq!(spearman(&x, &[1.0; 5]), None);
        // Ties take their mean rank.
        assert_eq!(ranks(&[2.0, 1.0, 2.0]), vec![2.5, 1.0, 2.5]);
    }
}
