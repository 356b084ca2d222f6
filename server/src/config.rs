//! The server's configuration: a TOML file (every key optional, unknown keys refused) plus the
//! command line, which wins over the file for `listen`, `data` and `local_pool`.
//!
//! ```toml
//! listen = "127.0.0.1:8080"
//! data = "/var/lib/myomesh"
//! local_pool = 8                 # ranks of a local pool under mpirun; 0: none
//! max_upload_bytes = 268435456   # surface uploads (413 above)
//! max_triangles = 5000000
//! max_ranks = 64                 # the largest pool a job may need
//! max_queued_per_user = 100      # 429 + Retry-After above
//! lease_seconds = 15
//! max_attempts = 3
//! retention_hours = 168
//!
//! [[tokens]]
//! name = "alice"
//! role = "user"                  # user | worker | admin
//! sha256 = "…"                   # hex sha256 of the token (or `token = "…"` in clear)
//! ```

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;

/// Every tunable of the service, with the defaults a single-machine install wants.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Address to listen on (the command line's `--listen` wins).
    pub listen: SocketAddr,
    /// Data directory: `myomesh.sqlite`, `surfaces/`, `artifacts/`, `tmp/`, token files.
    pub data: PathBuf,
    /// Ranks of the local pool started under mpirun (0: none; `--local-pool` wins).
    pub local_pool: usize,
    /// Largest surface upload, bytes (413 above).
    pub max_upload_bytes: u64,
    /// Largest artifact a pool may upload, bytes (413 above).
    pub max_artifact_bytes: u64,
    /// Largest JSON request body (job specs, worker calls), bytes.
    pub max_json_bytes: usize,
    /// Most triangles of an uploaded surface.
    pub max_triangles: usize,
    /// The largest rank count a pool may have: jobs needing more are refused (`too_large`).
    pub max_ranks: usize,
    /// Largest estimated output of one job, bytes.
    pub max_output_bytes: u64,
    /// Largest estimated peak memory of one rank, bytes.
    pub max_memory_bytes: u64,
    /// Queued (not yet leased) jobs one user may have; more answers 429.
    pub max_queued_per_user: usize,
    /// The `Retry-After` of a 429, seconds.
    pub retry_after_seconds: u64,
    /// A lease not renewed for this long expires and the job is requeued.
    pub lease_seconds: f64,
    /// How often pools are told to heartbeat.
    pub heartbeat_seconds: f64,
    /// Leases of one job before it fails as `attempts_exhausted`.
    pub max_attempts: u32,
    /// Artifacts of finished jobs are deleted this long after the job ended.
    pub retention_hours: f64,
    /// How often the scheduler looks for expired leases and expired artifacts.
    pub sweep_seconds: f64,
    /// Longest `?wait=` of a lease long poll.
    pub max_lease_wait_seconds: f64,
    /// Time limit of non-streaming requests.
    pub request_timeout_seconds: f64,
    /// Interval of SSE keep-alive comments.
    pub sse_keepalive_seconds: f64,
    /// Bearer tokens. Without any, an admin token is generated into `DATA/admin.token`.
    pub tokens: Vec<TokenConfig>,
    /// Optional Slurm auto-allocation (off by default).
    pub autoscale: Option<AutoscaleConfig>,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            listen: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data: PathBuf::from("myomesh-data"),
            local_pool: 0,
            max_upload_bytes: 256 << 20,
            max_artifact_bytes: 64 << 30,
            max_json_bytes: 1 << 20,
            max_triangles: 5_000_000,
            max_ranks: 64,
            max_output_bytes: 64 << 30,
            max_memory_bytes: 16 << 30,
            max_queued_per_user: 100,
            retry_after_seconds: 30,
            lease_seconds: 15.0,
            heartbeat_seconds: 3.0,
            max_attempts: 3,
            retention_hours: 168.0,
            sweep_seconds: 1.0,
            max_lease_wait_seconds: 60.0,
            request_timeout_seconds: 30.0,
            sse_keepalive_seconds: 15.0,
            tokens: Vec::new(),
            autoscale: None,
        }
    }
}

/// Who may use the service with which token.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Surfaces and jobs of its own.
    User,
    /// The worker API only.
    Worker,
    /// Everything, every user's jobs.
    Admin,
}

/// One token of the config file: either its sha256 (preferred) or the token in clear.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TokenConfig {
    /// The user (owner of surfaces and jobs) or pool operator name.
    pub name: String,
    pub role: Role,
    /// Hex sha256 of the token (`printf %s TOKEN | sha256sum`).
    #[serde(default)]
    pub sha256: Option<String>,
    /// The token itself (hashed when the config is loaded).
    #[serde(default)]
    pub token: Option<String>,
}

/// Submit a Slurm batch script when queued jobs need more ranks than the live pools have
/// (see `autoscale`). Off unless `enabled`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AutoscaleConfig {
    #[serde(default)]
    pub enabled: bool,
    /// The batch script (`deploy/slurm/myomesh-pool.sbatch`); submitted as
    /// `COMMAND --ntasks=N SCRIPT` with `MYOMESH_SERVER` and `MYOMESH_TOKEN_FILE` set.
    pub sbatch: PathBuf,
    /// The submit command.
    #[serde(default = "default_submit")]
    pub command: String,
    /// The server's URL as the compute nodes reach it.
    pub server_url: String,
    /// The worker token file the pools read (on a filesystem the nodes share).
    pub token_file: PathBuf,
    /// Wait at least this long between two submissions (a pending Slurm job takes time to
    /// start and register).
    #[serde(default = "default_cooldown")]
    pub cooldown_seconds: f64,
}

fn default_submit() -> String {
    "sbatch".into()
}

fn default_cooldown() -> f64 {
    300.0
}

/// A config that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Read { path: String, source: std::io::Error },
    #[error("config {path}: {source}")]
    Parse { path: String, source: Box<toml::de::Error> },
    #[error("config: {0}")]
    Invalid(String),
}

impl Config {
    /// Reads and checks a config file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { path: path.display().to_string(), source })?;
        Config::parse(&text).map_err(|e| match e {
            ConfigError::Parse { source, .. } => {
                ConfigError::Parse { path: path.display().to_string(), source }
            }
            other => other,
        })
    }

    /// Parses and checks config text.
    pub fn parse(text: &str) -> Result<Config, ConfigError> {
        let config: Config = toml::from_str(text)
            .map_err(|e| ConfigError::Parse { path: "<text>".into(), source: Box::new(e) })?;
        config.check()?;
        Ok(config)
    }

    /// Checks ranges and tokens.
    pub fn check(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        for (name, v) in [
            ("lease_seconds", self.lease_seconds),
            ("heartbeat_seconds", self.heartbeat_seconds),
            ("sweep_seconds", self.sweep_seconds),
            ("request_timeout_seconds", self.request_timeout_seconds),
            ("sse_keepalive_seconds", self.sse_keepalive_seconds),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{name} = {v}: a positive number of seconds"));
            }
        }
        if !(self.retention_hours.is_finite() && self.retention_hours >= 0.0) {
            return bad(format!("retention_hours = {}: ≥ 0", self.retention_hours));
        }
        if self.max_attempts == 0 {
            return bad("max_attempts = 0: at least 1".into());
        }
        if self.max_ranks == 0 {
            return bad("max_ranks = 0: at least 1".into());
        }
        for t in &self.tokens {
            match (&t.sha256, &t.token) {
                (Some(h), None) if h.len() == 64 && hex::decode(h).is_ok() => {}
                (Some(_), None) => {
                    return bad(format!("token {:?}: sha256 is not 64 hex digits", t.name));
                }
                (None, Some(tok)) if tok.len() >= 16 => {}
                (None, Some(_)) => {
                    return bad(format!("token {:?}: at least 16 characters", t.name));
                }
                _ => {
                    return bad(format!(
                        "token {:?}: give exactly one of sha256 and token",
                        t.name
                    ));
                }
            }
            if t.name.is_empty() {
                return bad("a token without a name".into());
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_config_is_the_default() {
        assert_eq!(Config::parse("").unwrap(), Config::default());
    }

    #[test]
    fn unknown_keys_and_bad_tokens_are_refused() {
        assert!(Config::parse("lease_secs = 3").is_err());
        let short = "[[tokens]]\nname = \"a\"\nrole = \"user\"\ntoken = \"short\"\n";
        assert!(Config::parse(short).unwrap_err().to_string().contains("16"));
    }

    #[test]
    fn the_example_config_parses() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/myomesh.example.toml");
        let c = Config::load(&path).unwrap();
        assert_eq!((c.tokens.len(), c.max_ranks, c.lease_seconds), (3, 64, 15.0));
        assert_eq!(c.data, PathBuf::from("/var/lib/myomesh"));
    }
}
