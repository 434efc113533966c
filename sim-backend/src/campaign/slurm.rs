//! A campaign as a Slurm array job: each array task runs one shard of the runs
//! (`campaign shard --shard i/n`), and a job that depends on the whole array
//! (`--dependency=afterok`) collects the rows and writes the report. The output directory
//! must be on storage every node sees, and this program at the same path on every node.

use super::{CampaignError, Plan, io_error};
use std::path::{Path, PathBuf};
use std::process::Command;

/// How the array job is asked for.
#[derive(Debug, Clone)]
pub struct SlurmOptions {
    /// Array tasks (shards).
    pub shards: u64,
    /// CPUs (and run threads) per task.
    pub cpus_per_task: u32,
    /// Partition, if not the cluster's default.
    pub partition: Option<String>,
    /// Time limit per task, as sbatch takes it (`HH:MM:SS`).
    pub time: Option<String>,
    /// Write the scripts but do not submit them.
    pub no_submit: bool,
}

/// What was written and submitted.
#[derive(Debug, Clone)]
pub struct Submitted {
    /// The array job's script.
    pub shard_script: PathBuf,
    /// The collect job's script.
    pub collect_script: PathBuf,
    /// The array job's id and the collect job's, if submitted.
    pub jobs: Option<(String, String)>,
}

/// Quote for a POSIX shell.
fn sh(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

fn absolute(p: &Path) -> Result<PathBuf, CampaignError> {
    std::fs::canonicalize(p).map_err(io_error(p))
}

fn sbatch(args: &[&str]) -> Result<String, CampaignError> {
    let out = Command::new("sbatch")
        .args(["--parsable"])
        .args(args)
        .output()
        .map_err(|e| CampaignError::Slurm(format!("cannot run sbatch: {e}")))?;
    if !out.status.success() {
        return Err(CampaignError::Slurm(format!(
            "sbatch {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    // `--parsable` prints `id` or `id;cluster`.
    let text = String::from_utf8_lossy(&out.stdout);
    let id = text.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() {
        return Err(CampaignError::Slurm("sbatch printed no job id".into()));
    }
    Ok(id)
}

/// Write the array and collect scripts into `<out>/slurm/` and submit them.
pub fn submit(plan: &Plan, out: &Path, opts: &SlurmOptions) -> Result<Submitted, CampaignError> {
    let out = absolute(out)?;
    let file = absolute(&plan.loaded.path)?;
    let exe = std::env::current_exe()
        .map_err(|e| CampaignError::Slurm(format!("cannot find this program: {e}")))?;
    let dir = out.join("slurm");
    std::fs::create_dir_all(&dir).map_err(io_error(&dir))?;
    let n = opts.shards.clamp(1, plan.runs().max(1));
    let name = format!("campaign-{}", plan.campaign().name);
    let mut common = format!(
        "#SBATCH --job-name={}\n#SBATCH --cpus-per-task={}\n",
        name, opts.cpus_per_task
    );
    if let Some(p) = &opts.partition {
        common.push_str(&format!("#SBATCH --partition={p}\n"));
    }
    if let Some(t) = &opts.time {
        common.push_str(&format!("#SBATCH --time={t}\n"));
    }
    let shard_script = dir.join("shard.sbatch");
    let shard_text = format!(
        "#!/bin/sh\n# Campaign {name}: array task i runs shard i/{n} of the runs.\n{common}\
         #SBATCH --array=0-{last}\n#SBATCH --output={log}\n\
         exec {exe} campaign shard {file} --out {out} --shard \"$SLURM_ARRAY_TASK_ID/{n}\" \
         --jobs {jobs} --quiet\n",
        last = n - 1,
        log = dir.join("shard-%a.log").display(),
        exe = sh(&exe.to_string_lossy()),
        file = sh(&file.to_string_lossy()),
        out = sh(&out.to_string_lossy()),
        jobs = opts.cpus_per_task,
    );
    std::fs::write(&shard_script, shard_text).map_err(io_error(&shard_script))?;
    let collect_script = dir.join("collect.sbatch");
    let collect_text = format!(
        "#!/bin/sh\n# Campaign {name}: gathers the shards' rows and writes the report.\n\
         #SBATCH --job-name={name}-collect\n#SBATCH --cpus-per-task=1\n{partition}\
         #SBATCH --output={log}\nexec {exe} campaign collect {out}\n",
        partition = opts
            .partition
            .as_ref()
            .map_or(String::new(), |p| format!("#SBATCH --partition={p}\n")),
        log = dir.join("collect.log").display(),
        exe = sh(&exe.to_string_lossy()),
        out = sh(&out.to_string_lossy()),
    );
    std::fs::write(&collect_script, collect_text).map_err(io_error(&collect_script))?;
    if opts.no_submit {
        return Ok(Submitted {
            shard_script,
            collect_script,
            jobs: None,
        });
    }
    let array = sbatch(&[&shard_script.to_string_lossy()])?;
    let dependency = format!("--dependency=afterok:{array}");
    let collect = sbatch(&[&dependency, &collect_script.to_string_lossy()])?;
    Ok(Submitted {
        shard_script,
        collect_script,
        jobs: Some((array, collect)),
    })
}
