//! `sim-backend campaign ...`: the command line of [`sim_backend::campaign`].

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use sim_backend::campaign::{
    self, CampaignError, Execution, OutDir, Plan, progress_bar, slurm, sweep,
};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// What to do with a campaign.
#[derive(Debug, Subcommand)]
pub enum CampaignCommand {
    /// Fly every run of a campaign on this machine's cores, then collect the table and write
    /// the report.
    ///
    /// Rows are appended to <out>/rows/local.csv as runs finish. Interrupted (Ctrl-C, SIGINT
    /// or SIGTERM), the runs in flight finish and are written, and the same command resumes
    /// without flying any finished run again. At the end <out>/runs.csv holds one row per
    /// run, sorted by run (the same bytes however the runs were split or interrupted), the
    /// host time per run is in <out>/wall_times.csv, and <out>/report.md with
    /// <out>/plots/*.png shows the distributions, pass rate, worst runs (with repro
    /// commands) and rank correlations.
    Run {
        /// The campaign file, e.g. configs/campaigns/floor-deploy-2-robustness.toml.
        file: PathBuf,
        /// Output directory (created; a directory of the same campaign is resumed).
        #[arg(long, short)]
        out: PathBuf,
        /// Runs in parallel (default: the CPUs this process may run on).
        #[arg(long, short)]
        jobs: Option<usize>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Fly one shard of a campaign's runs (runs k with k mod n = i) without collecting: the
    /// Slurm array task's command. Rows go to <out>/rows/shard-<i>-of-<n>.csv.
    Shard {
        /// The campaign file.
        file: PathBuf,
        /// Output directory, shared by all shards.
        #[arg(long, short)]
        out: PathBuf,
        /// `i/n`: this shard's index and the number of shards.
        #[arg(long)]
        shard: String,
        /// Runs in parallel (default: the CPUs this process may run on).
        #[arg(long, short)]
        jobs: Option<usize>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Gather every shard's rows in an output directory into runs.csv and write the report
    /// (fails, naming the first, if any run has no row yet).
    Collect {
        /// The output directory of `campaign run`, `shard` or `slurm`.
        out: PathBuf,
    },
    /// Write and submit the campaign as a Slurm array job with a dependent collect job.
    ///
    /// Writes <out>/slurm/shard.sbatch (an array of --shards tasks, each running `campaign
    /// shard`) and <out>/slurm/collect.sbatch (`campaign collect`, submitted with
    /// --dependency=afterok on the array), submits both with sbatch and prints the job ids.
    /// The output directory must be on storage every node mounts at the same path, and this
    /// program and the campaign's configs must be at the same paths on every node
    /// (docs/campaigns.md).
    Slurm {
        /// The campaign file.
        file: PathBuf,
        /// Output directory, on shared storage.
        #[arg(long, short)]
        out: PathBuf,
        /// Array tasks.
        #[arg(long, default_value_t = 4)]
        shards: u64,
        /// CPUs per array task (its run threads).
        #[arg(long, default_value_t = 1)]
        cpus_per_task: u32,
        /// Partition (default: the cluster's).
        #[arg(long)]
        partition: Option<String>,
        /// Time limit per task, e.g. 01:00:00.
        #[arg(long)]
        time: Option<String>,
        /// Write the scripts without submitting them.
        #[arg(long)]
        no_submit: bool,
    },
    /// Fly one run of a campaign again by itself and print its row; with --out, compare it
    /// with that directory's runs.csv (exit status 1 if they differ).
    Repro {
        /// The campaign file.
        file: PathBuf,
        /// The run's index.
        #[arg(long)]
        run: u64,
        /// An output directory whose runs.csv to compare with.
        #[arg(long, short)]
        out: Option<PathBuf>,
    },
    /// Run the campaign's [sweep]: candidates of gains each flown over the campaign's runs,
    /// the best and the file's gains flown again on fresh seeds.
    ///
    /// Writes <out>/sweep.csv (every candidate: gains, objective, figure means), sweep.md
    /// (the best gains against the file's on the fresh seeds), best-gains.toml (a fragment to
    /// put into configs/gains.toml) and gains.toml (the whole gains file with the best values,
    /// comments kept).
    Sweep {
        /// The campaign file with a [sweep] table.
        file: PathBuf,
        /// Output directory.
        #[arg(long, short)]
        out: PathBuf,
        /// Runs in parallel (default: the CPUs this process may run on).
        #[arg(long, short)]
        jobs: Option<usize>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
}

fn jobs(j: Option<usize>) -> usize {
    j.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1)
}

/// SIGINT and SIGTERM set the returned flag (the runs in flight then finish).
fn stop_flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("installing a handler")?;
    }
    Ok(stop)
}

fn print_report(r: &campaign::report::Report, out: &std::path::Path) {
    println!(
        "{} runs: {} passed ({:.1} %), {} could not be flown",
        r.runs,
        r.passed,
        100.0 * r.passed as f64 / r.runs.max(1) as f64,
        r.errors
    );
    println!("  wrote {}", out.join("runs.csv").display());
    for f in &r.files {
        println!("  wrote {}", f.display());
    }
}

/// Execute a campaign command.
pub fn execute(command: CampaignCommand) -> Result<()> {
    match command {
        CampaignCommand::Run {
            file,
            out,
            jobs: j,
            quiet,
        } => {
            let plan = Plan::load(&file)?;
            let dir = OutDir::prepare(&out, &plan)?;
            let stop = stop_flag()?;
            let bar = progress_bar(plan.runs(), quiet);
            bar.set_message(plan.campaign().name.clone());
            let exec = Execution {
                jobs: jobs(j),
                stop,
                bar: &bar,
            };
            let result = campaign::run_shard(&plan, &dir, (0, 1), "local", &exec);
            bar.finish_and_clear();
            result?;
            let report = campaign::collect(&plan, &dir)?;
            print_report(&report, &out);
            Ok(())
        }
        CampaignCommand::Shard {
            file,
            out,
            shard,
            jobs: j,
            quiet,
        } => {
            let plan = Plan::load(&file)?;
            let (i, n) = campaign::parse_shard(&shard)?;
            let dir = OutDir::prepare(&out, &plan)?;
            let stop = stop_flag()?;
            let bar = progress_bar(plan.runs(), quiet);
            let exec = Execution {
                jobs: jobs(j),
                stop,
                bar: &bar,
            };
            let done =
                campaign::run_shard(&plan, &dir, (i, n), &format!("shard-{i}-of-{n}"), &exec);
            bar.finish_and_clear();
            println!("shard {i}/{n}: {} run(s) flown", done?);
            Ok(())
        }
        CampaignCommand::Collect { out } => {
            let file = OutDir::campaign_file(&out)?;
            let plan = Plan::load(&file)?;
            let dir = OutDir::prepare(&out, &plan)?;
            let report = campaign::collect(&plan, &dir)?;
            print_report(&report, &out);
            Ok(())
        }
        CampaignCommand::Slurm {
            file,
            out,
            shards,
            cpus_per_task,
            partition,
            time,
            no_submit,
        } => {
            let plan = Plan::load(&file)?;
            OutDir::prepare(&out, &plan)?;
            let sub = slurm::submit(
                &plan,
                &out,
                &slurm::SlurmOptions {
                    shards,
                    cpus_per_task: cpus_per_task.max(1),
                    partition,
                    time,
                    no_submit,
                },
            )?;
            println!("wrote {}", sub.shard_script.display());
            println!("wrote {}", sub.collect_script.display());
            if let Some((array, collect)) = sub.jobs {
                println!("submitted array job {array} and collect job {collect}");
            }
            Ok(())
        }
        CampaignCommand::Repro { file, run, out } => {
            let plan = Plan::load(&file)?;
            let (line, recorded) = campaign::repro(&plan, run, out.as_deref())?;
            println!("{}", plan.header());
            println!("{line}");
            match (out, recorded) {
                (None, _) => Ok(()),
                (Some(dir), None) => bail!("run {run} has no row in {}", dir.display()),
                (Some(_), Some(r)) if r == line => {
                    println!("identical to the row in runs.csv");
                    Ok(())
                }
                (Some(_), Some(r)) => bail!("differs from the row in runs.csv:\n{r}"),
            }
        }
        CampaignCommand::Sweep {
            file,
            out,
            jobs: j,
            quiet,
        } => {
            let plan = Plan::load(&file)?;
            let stop = stop_flag()?;
            let bar = progress_bar(1, quiet);
            let exec = Execution {
                jobs: jobs(j),
                stop,
                bar: &bar,
            };
            let result = sweep::run_sweep(&plan, &out, &exec);
            bar.finish_and_clear();
            let r = result.map_err(|e: CampaignError| anyhow::anyhow!(e))?;
            println!(
                "{} candidates; best {} objective {:.5} (tuning runs)",
                r.candidates.len(),
                r.best,
                r.candidates.get(r.best).map_or(f64::NAN, |c| c.objective)
            );
            println!(
                "fresh runs: objective best {:.5}, gains file {:.5}",
                r.best_fresh.objective, r.base_fresh.objective
            );
            for f in &r.files {
                println!("  wrote {}", f.display());
            }
            Ok(())
        }
    }
}
