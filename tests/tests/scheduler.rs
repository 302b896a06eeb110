//! The deploy scripts under real schedulers' conventions: a single-node Slurm started on
//! loopback from Debian's packages (munged, slurmctld, slurmd, stopped when the test ends) runs
//! `deploy/slurm/submit.sh` — the fit job, a 3-task array of `deploy/describe-shard.sh`, the merge
//! — and the merged matrix equals the unsharded run's bytes; the Kubernetes Indexed Job of
//! `deploy/kubernetes/` is run as its pods would run, one `describe-shard.sh` per completion
//! index with the Job's environment, seven at a time under `xargs -P`, then its merge Job.

use std::fs;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use vpr_tests::{run_vpr, shared_dir, vpr_bin};

/// The repository's `deploy/` folder.
fn deploy() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

/// The project's manifests.
fn manifests() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../data-manifests")
}

/// DenseVLAD small enough to learn in seconds: a technique whose shards need the fit first.
const DENSEVLAD_SETS: &str = "--set words=16 --set kmeans_iterations=5 \
    --set training_descriptors=5000 --set pca_dims=32";

/// The unsharded run's merged bytes (describe 0/1 into `whole`, then merge), in `cwd` with the
/// store at `artifacts`.
fn unsharded(cwd: &Path, artifacts: &Path, dataset: &str, technique: &str, sets: &str) -> Vec<u8> {
    let artifacts = artifacts.to_str().unwrap();
    let mut args = vec![
        "--artifacts",
        artifacts,
        "describe",
        "--dataset",
        dataset,
        "--side",
        "ref",
        "--technique",
        technique,
        "--out",
        "whole",
    ];
    args.extend(sets.split_whitespace());
    run_vpr(&args, cwd);
    run_vpr(&["index", "merge", "whole", "--out", "whole.npy"], cwd);
    fs::read(cwd.join("whole.npy")).unwrap()
}

/// A free TCP port on loopback (free when asked; the daemons bind it a moment later).
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Says why the test cannot run: a failure under CI (setup installs what it needs), a note
/// outside it.
fn cannot_run(why: &str) {
    assert!(std::env::var_os("CI").is_none(), "{why}");
    eprintln!("not run: {why}");
}

/// A one-node Slurm cluster on loopback, in a folder of its own: munged, slurmctld and slurmd
/// run as children, in the foreground, and are stopped on drop.
struct Slurm {
    dir: PathBuf,
    daemons: Vec<Child>,
}

impl Slurm {
    /// Starts the cluster in `dir` and waits (at most 60 s) for its node to be idle; `None`
    /// (after [`cannot_run`]) without root or Slurm's programs.
    fn start(dir: &Path) -> Option<Slurm> {
        let is_root = Command::new("id")
            .arg("-u")
            .output()
            .is_ok_and(|o| o.stdout.trim_ascii() == b"0");
        if !is_root {
            cannot_run("the Slurm test runs its daemons as root (SlurmUser=root)");
            return None;
        }
        let tools = [
            ("munged", "munge"),
            ("slurmctld", "slurmctld"),
            ("slurmd", "slurmd"),
            ("sbatch", "slurm-client"),
        ];
        if let Some((_, package)) = tools.iter().find(|(program, _)| !on_path(program)) {
            cannot_run(&format!(
                "Slurm is not installed: no {package} (`cargo xtask setup` installs Debian's munge, slurmctld, slurmd and slurm-client)"
            ));
            return None;
        }
        for sub in ["munge", "state", "spool", "log"] {
            fs::create_dir_all(dir.join(sub)).unwrap();
        }
        let key = dir.join("munge/munge.key");
        // munged's key: random, as `mungekey` makes it (the cluster lives only for this test).
        let mut secret = vec![0u8; 1024];
        std::io::Read::read_exact(&mut fs::File::open("/dev/urandom").unwrap(), &mut secret)
            .unwrap();
        fs::write(&key, secret).unwrap();
        use std::os::unix::fs::PermissionsExt;
        fs::set_permissions(&key, fs::Permissions::from_mode(0o400)).unwrap();
        fs::set_permissions(dir.join("munge"), fs::Permissions::from_mode(0o755)).unwrap();
        let socket = dir.join("munge/socket");
        let p = |sub: &str| dir.join(sub).to_str().unwrap().to_owned();
        let conf = format!(
            "ClusterName=vpr-test\n\
             SlurmctldHost=localhost(127.0.0.1)\n\
             SlurmctldPort={ctld}\nSlurmdPort={slurmd}\n\
             AuthType=auth/munge\nCredType=cred/munge\nAuthInfo=socket={socket}\n\
             SlurmUser=root\nSlurmdUser=root\n\
             StateSaveLocation={state}\nSlurmdSpoolDir={spool}\n\
             SlurmctldPidFile={log}/slurmctld.pid\nSlurmdPidFile={log}/slurmd.pid\n\
             SlurmctldLogFile={log}/slurmctld.log\nSlurmdLogFile={log}/slurmd.log\n\
             ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\n\
             JobAcctGatherType=jobacct_gather/none\nAccountingStorageType=accounting_storage/none\n\
             SchedulerType=sched/backfill\nSelectType=select/cons_tres\nSelectTypeParameters=CR_Core\n\
             MpiDefault=none\nReturnToService=2\nSwitchType=switch/none\n\
             NodeName=vpr-node NodeHostname=localhost NodeAddr=127.0.0.1 CPUs=2 RealMemory=1000 State=UNKNOWN\n\
             PartitionName=test Nodes=vpr-node Default=YES MaxTime=60 State=UP\n",
            ctld = free_port(),
            slurmd = free_port(),
            socket = socket.display(),
            state = p("state"),
            spool = p("spool"),
            log = p("log"),
        );
        fs::write(dir.join("slurm.conf"), conf).unwrap();
        let mut slurm = Slurm {
            dir: dir.to_owned(),
            daemons: Vec::new(),
        };
        let spawn = |program: &str, args: &[&str]| {
            Command::new(program)
                .args(args)
                .env("SLURM_CONF", dir.join("slurm.conf"))
                .stdout(Stdio::null())
                .stderr(fs::File::create(dir.join(format!("log/{program}.stderr"))).unwrap())
                .spawn()
                .unwrap_or_else(|e| panic!("{program}: {e}"))
        };
        let munge = dir.join("munge");
        let (key, seed, pid, log) = (
            key.display().to_string(),
            munge.join("seed").display().to_string(),
            munge.join("pid").display().to_string(),
            dir.join("log/munged.log").display().to_string(),
        );
        let socket_arg = format!("--socket={}", socket.display());
        slurm.daemons.push(spawn(
            "munged",
            &[
                "--foreground",
                "--force",
                &socket_arg,
                &format!("--key-file={key}"),
                &format!("--seed-file={seed}"),
                &format!("--pid-file={pid}"),
                &format!("--log-file={log}"),
            ],
        ));
        slurm.wait_for("munged's socket", || socket.exists());
        slurm.daemons.push(spawn("slurmctld", &["-D", "-i"]));
        slurm
            .daemons
            .push(spawn("slurmd", &["-D", "-N", "vpr-node"]));
        slurm.wait_for("the node to be idle", || {
            slurm
                .command("sinfo")
                .args(["-h", "-N", "-o", "%T"])
                .output()
                .is_ok_and(|o| o.stdout.starts_with(b"idle"))
        });
        Some(slurm)
    }

    /// A Slurm client command for this cluster.
    fn command(&self, program: &str) -> Command {
        let mut command = Command::new(program);
        command.env("SLURM_CONF", self.dir.join("slurm.conf"));
        command
    }

    /// Waits for `ready`, at most 60 s, failing with the daemons' logs.
    fn wait_for(&self, what: &str, mut ready: impl FnMut() -> bool) {
        let deadline = Instant::now() + Duration::from_secs(60);
        while !ready() {
            assert!(
                Instant::now() < deadline,
                "Slurm: no {what} after 60 s\n{}",
                self.logs()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// The daemons' logs, for failure messages.
    fn logs(&self) -> String {
        let mut all = String::new();
        for entry in fs::read_dir(self.dir.join("log")).unwrap().flatten() {
            let text = fs::read_to_string(entry.path()).unwrap_or_default();
            let tail: Vec<&str> = text.lines().rev().take(20).collect();
            all += &format!("== {}\n", entry.path().display());
            all += &tail.into_iter().rev().collect::<Vec<_>>().join("\n");
            all.push('\n');
        }
        all
    }
}

impl Drop for Slurm {
    fn drop(&mut self) {
        // Jobs first (a failed or timed-out test may leave some running under slurmstepd),
        // bounded; then the daemons, this test's own children.
        let _ = self
            .command("timeout")
            .args(["20", "scancel", "--user", "root"])
            .stderr(Stdio::null())
            .status();
        for daemon in self.daemons.iter_mut().rev() {
            let _ = daemon.kill();
            let _ = daemon.wait();
        }
    }
}

#[test]
fn a_slurm_job_array_describes_the_shards_and_the_merge_equals_the_unsharded_run() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let cwd = tmp.path();
    let Some(slurm) = Slurm::start(&cwd.join("slurm")) else {
        return;
    };
    let dataset = shared.join("datasets/corridor");
    let dataset = dataset.to_str().unwrap();
    let artifacts = cwd.join("artifacts");
    // sbatch --wait returns when the merge ends; `timeout` bounds the whole chain.
    let out = slurm
        .command("timeout")
        .args(["600", "sh"])
        .arg(deploy().join("slurm/submit.sh"))
        .args(["3", "merged.npy"])
        .current_dir(cwd)
        .env("VPR", vpr_bin())
        .env("VPR_MANIFESTS", manifests())
        .env("VPR_ARTIFACTS", &artifacts)
        .env("VPR_DATASET", dataset)
        .env("VPR_SIDE", "ref")
        .env("VPR_TECHNIQUE", "densevlad-128")
        .env("VPR_DESCRIBE_ARGS", DENSEVLAD_SETS)
        .env("VPR_SHARDS_DIR", cwd.join("shards"))
        .env("VPR_WAIT", "1")
        .output()
        .unwrap();
    let job_logs = || {
        let mut all = String::new();
        for entry in fs::read_dir(cwd).unwrap().flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with("vpr-") && name.ends_with(".out") {
                all += &format!("== {name}\n{}\n", fs::read_to_string(entry.path()).unwrap());
            }
        }
        all
    };
    assert!(
        out.status.success(),
        "submit.sh failed: {}\n{}\n{}",
        String::from_utf8_lossy(&out.stderr),
        job_logs(),
        slurm.logs()
    );
    // The three array tasks ran (each wrote its shard and said so in its log).
    let logs = job_logs();
    for i in 0..3 {
        assert!(
            logs.contains(&format!(
                "shard {i}/3 of densevlad-128 references of corridor"
            )),
            "{logs}"
        );
    }
    assert!(
        logs.contains("learned state kept in the artifact store"),
        "{logs}"
    );
    let merged = fs::read(cwd.join("merged.npy")).unwrap();
    let whole = unsharded(cwd, &artifacts, dataset, "densevlad-128", DENSEVLAD_SETS);
    assert!(
        merged == whole,
        "the Slurm array's merge differs from the unsharded run"
    );
    drop(slurm);
}

/// A Kubernetes Job's manifest, parsed.
fn job(name: &str) -> serde_yaml_ng::Value {
    let path = deploy().join("kubernetes").join(name);
    serde_yaml_ng::from_str(&fs::read_to_string(&path).unwrap())
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The Job's one container.
fn container(job: &serde_yaml_ng::Value) -> &serde_yaml_ng::Value {
    let containers = job["spec"]["template"]["spec"]["containers"]
        .as_sequence()
        .unwrap();
    assert_eq!(containers.len(), 1);
    &containers[0]
}

/// A container's command, with the Job's mount paths moved under `root`.
fn command_of(container: &serde_yaml_ng::Value, root: &Path) -> Vec<String> {
    container["command"]
        .as_sequence()
        .unwrap()
        .iter()
        .map(|a| remap(a.as_str().unwrap(), root))
        .collect()
}

/// A path of the Job's volumes (`/data`, `/opt/vpr`), alone or after `--flag=`, as this test
/// lays them out under `root`: the shared dataset, the repository (deploy folder, manifests),
/// `root` for the rest of the volume.
fn remap(value: &str, root: &Path) -> String {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let places = [
        ("/data/datasets/nordland", root.join("dataset")),
        ("/data", root.to_owned()),
        ("/opt/vpr", repo),
    ];
    let at = value.find('/').unwrap_or(value.len());
    let (head, path) = value.split_at(at);
    for (from, to) in places {
        if let Some(rest) = path.strip_prefix(from) {
            return format!("{head}{}{rest}", to.display());
        }
    }
    value.to_owned()
}

/// Whether `program` is on `PATH`.
fn on_path(program: &str) -> bool {
    std::env::var_os("PATH")
        .is_some_and(|paths| std::env::split_paths(&paths).any(|dir| dir.join(program).is_file()))
}

#[test]
fn the_kubernetes_indexed_job_run_as_its_pods_gives_the_unsharded_bytes() {
    let Some(shared) = shared_dir() else { return };
    if !on_path("xargs") {
        return cannot_run("xargs is missing");
    }
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    // The Job's dataset on the volume is the shared corridor.
    std::os::unix::fs::symlink(shared.join("datasets/corridor"), root.join("dataset")).unwrap();
    let describe = job("describe-job.yaml");
    assert_eq!(describe["kind"], "Job");
    assert_eq!(describe["spec"]["completionMode"], "Indexed");
    let completions = describe["spec"]["completions"].as_u64().unwrap();
    let describe_pod = container(&describe);
    let env: Vec<(String, String)> = describe_pod["env"]
        .as_sequence()
        .unwrap()
        .iter()
        .map(|e| {
            let (name, value) = (e["name"].as_str().unwrap(), e["value"].as_str().unwrap());
            (name.to_owned(), remap(value, root))
        })
        .collect();
    let var = |name: &str| env.iter().find(|(n, _)| n == name).map(|(_, v)| v.clone());
    assert_eq!(
        var("VPR_SHARD_COUNT"),
        Some(completions.to_string()),
        "VPR_SHARD_COUNT must equal the Job's completions"
    );
    let technique = var("VPR_TECHNIQUE").unwrap();

    // The fit Job's command, then every pod of the Indexed Job, `completions` at a time as its
    // parallelism, then the merge Job's command.
    let run_pod = |command: &[String], extra_env: &[(String, String)]| {
        let mut cmd = Command::new(if command[0] == "vpr" {
            vpr_bin().display().to_string()
        } else {
            command[0].clone()
        });
        cmd.args(&command[1..])
            .current_dir(root)
            .env("VPR", vpr_bin())
            .env("VPR_MANIFESTS", manifests())
            .envs(extra_env.iter().cloned());
        let out = cmd.output().unwrap();
        assert!(
            out.status.success(),
            "{command:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let fit = job("fit-job.yaml");
    let fit_pod = container(&fit);
    let fit_env: Vec<(String, String)> = fit_pod["env"]
        .as_sequence()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e["name"].as_str().unwrap().to_owned(),
                remap(e["value"].as_str().unwrap(), root),
            )
        })
        .collect();
    run_pod(&command_of(fit_pod, root), &fit_env);
    let pod = command_of(describe_pod, root);
    let parallelism = describe["spec"]["parallelism"]
        .as_u64()
        .unwrap()
        .to_string();
    let mut xargs = Command::new("xargs");
    xargs
        .args(["-P", &parallelism, "-I{}", "env", "JOB_COMPLETION_INDEX={}"])
        .args(&pod)
        .current_dir(root)
        .env("VPR", vpr_bin())
        .env("VPR_MANIFESTS", manifests())
        .envs(env.iter().cloned())
        .stdin(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = xargs.spawn().unwrap();
    {
        use std::io::Write;
        let indices: String = (0..completions).map(|i| format!("{i}\n")).collect();
        child
            .stdin
            .take()
            .unwrap()
            .write_all(indices.as_bytes())
            .unwrap();
    }
    let out = child.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the pods failed: {said}");
    for i in 0..completions {
        assert!(
            said.contains(&format!("shard {i}/{completions} of {technique}")),
            "{said}"
        );
    }
    let merge = job("merge-job.yaml");
    let merge_command = command_of(container(&merge), root);
    run_pod(&merge_command, &[]);
    let merged_path = merge_command
        .iter()
        .find_map(|a| a.strip_prefix("--out="))
        .unwrap()
        .to_owned();
    let merged = fs::read(&merged_path).unwrap();
    let whole = unsharded(
        root,
        &root.join("artifacts"),
        root.join("dataset").to_str().unwrap(),
        &technique,
        "",
    );
    assert!(
        merged == whole,
        "the Indexed Job's merge differs from the unsharded run"
    );
}
