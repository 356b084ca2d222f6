//! `deploy/`: the systemd units verify (`systemd-analyze verify`, else a key check) and their
//! commands run; the Slurm batch script builds the right `srun` / `mpirun` command (stub
//! launchers on PATH) and, under the real mpirun, starts a pool that serves a job.

use crate::cli::{Server, TempDir, bin, code, muscle, stderr, stdout};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn deploy() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

fn release() -> PathBuf {
    bin("myomesh-server").parent().unwrap().to_path_buf()
}

/// A unit with the install paths pointed at this build.
fn unit_here(name: &str) -> String {
    let text = std::fs::read_to_string(deploy().join("systemd").join(name)).unwrap();
    text.replace("/usr/local/bin/", &format!("{}/", release().display()))
}

fn exec_start(unit: &str) -> Vec<String> {
    let line = unit.lines().find(|l| l.starts_with("ExecStart=")).expect("an ExecStart line");
    line["ExecStart=".len()..].split_whitespace().map(String::from).collect()
}

#[test]
fn systemd_units_verify() {
    let dir = TempDir::new("units");
    for name in ["myomesh-server.service", "myomesh-pool@.service"] {
        let text = unit_here(name);
        std::fs::write(dir.0.join(name), &text).unwrap();
        check_keys(name, &text);
    }
    std::fs::copy(dir.0.join("myomesh-pool@.service"), dir.0.join("myomesh-pool@8.service"))
        .unwrap();
    match Command::new("systemd-analyze")
        .args(["verify", "./myomesh-server.service", "./myomesh-pool@8.service"])
        .current_dir(&dir.0)
        .output()
    {
        Ok(o) => {
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(o.status.success(), "systemd-analyze verify:\n{err}");
            assert!(!err.contains("nknown"), "systemd-analyze verify warns:\n{err}");
        }
        Err(_) => eprintln!("systemd-analyze is not installed: checked the unit keys only"),
    }
}

/// Every line is a comment, a known section or `Key=value` with a key systemd knows.
fn check_keys(name: &str, text: &str) {
    const KEYS: &[&str] = &[
        "Description",
        "Documentation",
        "After",
        "Wants",
        "Type",
        "User",
        "Group",
        "ExecStart",
        "Environment",
        "EnvironmentFile",
        "StateDirectory",
        "StateDirectoryMode",
        "KillSignal",
        "KillMode",
        "TimeoutStopSec",
        "Restart",
        "RestartSec",
        "LimitNOFILE",
        "NoNewPrivileges",
        "ProtectSystem",
        "ProtectHome",
        "PrivateTmp",
        "PrivateDevices",
        "ProtectKernelTunables",
        "ProtectControlGroups",
        "RestrictSUIDSGID",
        "UMask",
        "LoadCredential",
        "WantedBy",
    ];
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') || ["[Unit]", "[Service]", "[Install]"].contains(&l) {
            continue;
        }
        let key = l.split_once('=').map(|(k, _)| k).unwrap_or("");
        assert!(KEYS.contains(&key), "{name}:{}: unknown line {l:?}", i + 1);
    }
}

/// The flags the units pass exist in the binaries' --help.
#[test]
fn unit_commands_take_these_flags() {
    let server = exec_start(&unit_here("myomesh-server.service"));
    let help = Command::new(&server[0]).arg("--help").output().unwrap();
    let help = String::from_utf8_lossy(&help.stdout);
    for flag in server.iter().filter(|a| a.starts_with("--")) {
        assert!(help.contains(flag.as_str()), "myomesh-server has no {flag}:\n{help}");
    }
    let pool = exec_start(&unit_here("myomesh-pool@.service"));
    let worker = pool.iter().position(|a| a.ends_with("myomesh-worker")).expect("the worker");
    assert_eq!(pool[worker + 1], "pool");
    let help = Command::new(&pool[worker]).args(["pool", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&help.stdout);
    for flag in pool[worker + 1..].iter().filter(|a| a.starts_with("--")) {
        assert!(help.contains(flag.as_str()), "myomesh-worker pool has no {flag}:\n{help}");
    }
}

/// The server unit's command line, with this build, a temp data dir and the example config
/// (when the server's engineer has written it), on a loopback port: healthy, then a clean stop.
#[test]
fn server_unit_command_serves_and_stops_on_sigterm() {
    let dir = TempDir::new("unit-run");
    let example = deploy().join("myomesh.example.toml");
    let mut args = exec_start(&unit_here("myomesh-server.service"));
    for a in args.iter_mut() {
        if a == "/etc/myomesh/myomesh.toml" {
            if example.exists() {
                *a = example.to_str().unwrap().to_string();
            } else {
                eprintln!(
                    "deploy/myomesh.example.toml does not exist yet: an empty config instead"
                );
                std::fs::write(dir.0.join("empty.toml"), "").unwrap();
                *a = dir.0.join("empty.toml").to_str().unwrap().to_string();
            }
        } else if a == "/var/lib/myomesh" {
            *a = dir.0.join("data").to_str().unwrap().to_string();
        }
    }
    let mut child = Command::new(&args[0])
        .args(&args[1..])
        .args(["--listen", "127.0.0.1:0", "--local-pool", "0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let out = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for l in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if let Some(i) = l.find("http://") {
                let _ = tx.send(l[i..].trim().to_string());
            }
        }
    });
    let url = rx.recv_timeout(Duration::from_secs(30)).expect("the server printed its address");
    let c = myomesh_client::BlockingClient::new(&url, "none").unwrap();
    c.healthz().unwrap();
    Command::new("kill").arg(child.id().to_string()).status().unwrap();
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(t.elapsed() < Duration::from_secs(20), "no clean stop within 20 s of SIGTERM");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "exit after SIGTERM: {status}");
}

/// Stub `srun` / `mpirun` that record their arguments.
fn stubs(dir: &Path) -> PathBuf {
    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    for name in ["srun", "mpirun"] {
        let p = bin.join(name);
        std::fs::write(&p, format!("#!/bin/sh\necho {name} \"$@\" > \"$STUB_LOG\"\n")).unwrap();
        Command::new("chmod").arg("+x").arg(&p).status().unwrap();
    }
    bin
}

fn sbatch(dir: &Path, envs: &[(&str, &str)]) -> (std::process::Output, String) {
    let log = dir.join("launch.log");
    let _ = std::fs::remove_file(&log);
    let path = format!("{}:{}", stubs(dir).display(), std::env::var("PATH").unwrap_or_default());
    let mut c = Command::new("bash");
    c.arg(deploy().join("slurm/myomesh-pool.sbatch"))
        .env("PATH", path)
        .env("STUB_LOG", &log)
        .env_remove("MYOMESH_SERVER")
        .env_remove("SLURM_NTASKS");
    for (k, v) in envs {
        c.env(k, v);
    }
    let o = c.output().unwrap();
    (o, std::fs::read_to_string(&log).unwrap_or_default().trim().to_string())
}

#[test]
fn slurm_script_launches_the_pool() {
    let dir = TempDir::new("sbatch");
    let token = dir.0.join("worker.token");
    std::fs::write(&token, "secret\n").unwrap();
    let tf = token.to_str().unwrap();
    let common = [
        ("MYOMESH_SERVER", "http://10.1.2.3:8080"),
        ("MYOMESH_TOKEN_FILE", tf),
        ("MYOMESH_WORKER", "/opt/myomesh/myomesh-worker"),
        ("SLURM_NTASKS", "64"),
    ];
    let (o, cmd) = sbatch(&dir.0, &common);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let want = format!(
        "srun --kill-on-bad-exit=1 --ntasks=64 /opt/myomesh/myomesh-worker pool --server \
         http://10.1.2.3:8080 --token-file {tf}"
    );
    assert_eq!(cmd, want);
    let mut env = common.to_vec();
    env.extend([
        ("MYOMESH_LAUNCHER", "mpirun"),
        ("MYOMESH_HOSTFILE", "hosts"),
        ("MYOMESH_POOL_ARGS", "--max-jobs 3"),
    ]);
    let (o, cmd) = sbatch(&dir.0, &env);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(
        cmd,
        format!(
            "mpirun --hostfile hosts -n 64 /opt/myomesh/myomesh-worker pool --server \
             http://10.1.2.3:8080 --token-file {tf} --max-jobs 3"
        )
    );
    // No server, an unreadable token file: refused before anything is launched.
    let (o, cmd) = sbatch(&dir.0, &[("MYOMESH_TOKEN_FILE", tf)]);
    assert!(code(&o) != 0 && cmd.is_empty() && stderr(&o).contains("MYOMESH_SERVER"));
    let (o, cmd) =
        sbatch(&dir.0, &[("MYOMESH_SERVER", "http://x:1"), ("MYOMESH_TOKEN_FILE", "/nope")]);
    assert!(code(&o) == 2 && cmd.is_empty(), "{}", stderr(&o));
    // Every #SBATCH directive comes before the first command (sbatch ignores later ones).
    let script = std::fs::read_to_string(deploy().join("slurm/myomesh-pool.sbatch")).unwrap();
    let first_cmd =
        script.lines().position(|l| !l.trim().is_empty() && !l.starts_with('#')).unwrap();
    let last_directive =
        script.lines().collect::<Vec<_>>().iter().rposition(|l| l.starts_with("#SBATCH")).unwrap();
    assert!(last_directive < first_cmd);
}

/// The batch script under the real mpirun with the real worker (as on a node after sbatch),
/// against the real server: the pool it starts serves a job, then stops (--max-jobs 1).
#[test]
fn slurm_script_pool_serves_a_job() {
    // A config with a user and a worker token (the embedded default has an admin token only).
    let dir = TempDir::new("sbatch-real");
    let cfg = dir.0.join("server.toml");
    std::fs::write(
        &cfg,
        "[[tokens]]\nname = \"lab\"\nrole = \"user\"\ntoken = \"user-secret-0123456789\"\n\n\
         [[tokens]]\nname = \"slurm\"\nrole = \"worker\"\ntoken = \"worker-secret-0123456789\"\n",
    )
    .unwrap();
    let token = dir.0.join("worker.token");
    std::fs::write(&token, "worker-secret-0123456789\n").unwrap();
    let stl = muscle(&dir.0);
    let server = Server::launch(dir, &["--config", cfg.to_str().unwrap()]);
    let submit = Command::new(bin("myomesh"))
        .args(["--server", &server.url, "--token", "user-secret-0123456789", "--json", "submit"])
        .arg(&stl)
        .args(["--z-range", "40:260", "--slices", "9"])
        .env("MYOMESH_CONFIG", "/nonexistent")
        .output()
        .unwrap();
    assert_eq!(code(&submit), 0, "{}", stderr(&submit));
    let job: myomesh_proto::api::JobInfo = serde_json::from_slice(&submit.stdout).unwrap();
    // Bounded: `timeout` ends a pool that never finishes (the script execs mpirun).
    let pool = Command::new("timeout")
        .args(["120", "bash"])
        .arg(deploy().join("slurm/myomesh-pool.sbatch"))
        .env("MYOMESH_SERVER", &server.url)
        .env("MYOMESH_TOKEN_FILE", &token)
        .env("MYOMESH_WORKER", bin("myomesh-worker"))
        .env("MYOMESH_LAUNCHER", "mpirun")
        .env("MYOMESH_RANKS", "1")
        .env("MYOMESH_POOL_ARGS", "--max-jobs 1 --poll-seconds 2")
        .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        .env("OMPI_MCA_rmaps_base_oversubscribe", "1")
        .env_remove("SLURM_NTASKS")
        .output()
        .unwrap();
    let status = Command::new(bin("myomesh"))
        .args([
            "--server",
            &server.url,
            "--token",
            "user-secret-0123456789",
            "--json",
            "status",
            &job.id,
        ])
        .env("MYOMESH_CONFIG", "/nonexistent")
        .output()
        .unwrap();
    let done: myomesh_proto::api::JobInfo = serde_json::from_slice(&status.stdout).unwrap();
    assert_eq!(
        done.state,
        myomesh_proto::api::JobState::Succeeded,
        "pool exit {:?}\npool stderr:\n{}\njob: {}",
        pool.status.code(),
        stderr(&pool),
        stdout(&status)
    );
    assert_eq!(code(&pool), 0, "the pool stops after --max-jobs 1: {}", stderr(&pool));
}
