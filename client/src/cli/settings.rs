//! Where the server URL and the token come from, first match wins:
//! 1. the flags `--server`, `--token`, `--token-file`;
//! 2. the environment: `MYOMESH_SERVER`, `MYOMESH_TOKEN`, `MYOMESH_TOKEN_FILE`;
//! 3. the config file `$MYOMESH_CONFIG`, else `$XDG_CONFIG_HOME/myomesh/config.toml`, else
//!    `~/.config/myomesh/config.toml`, with the keys `server`, `token_file` (relative paths
//!    are relative to the config file) and `token`.

use anyhow::{Context, Result, bail};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The resolved connection settings.
#[derive(Debug, Clone)]
pub struct Connection {
    pub server: String,
    pub token: String,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ConfigFile {
    server: Option<String>,
    token_file: Option<PathBuf>,
    token: Option<String>,
}

pub fn resolve(
    server: Option<&str>,
    token: Option<&str>,
    token_file: Option<&Path>,
) -> Result<Connection> {
    let env = |k: &str| std::env::var(k).ok().filter(|v| !v.trim().is_empty());
    let (config_path, config) = load_config()?;
    let from_config = |what: &str| format!("the config file {}'s {what}", config_path.display());
    let server = server
        .map(String::from)
        .or_else(|| env("MYOMESH_SERVER"))
        .or(config.server.clone())
        .context(
            "no server: pass --server URL, set MYOMESH_SERVER, or put server = \"http://HOST:PORT\" \
             in ~/.config/myomesh/config.toml",
        )?;
    let token = if let Some(t) = token {
        t.to_string()
    } else if let Some(f) = token_file {
        read_token(f)?
    } else if let Some(t) = env("MYOMESH_TOKEN") {
        t
    } else if let Some(f) = env("MYOMESH_TOKEN_FILE") {
        read_token(Path::new(&f))?
    } else if let Some(f) = &config.token_file {
        let base = config_path.parent().unwrap_or(Path::new("."));
        read_token(&base.join(f)).with_context(|| from_config("token_file"))?
    } else if let Some(t) = &config.token {
        t.clone()
    } else {
        bail!(
            "no token: pass --token-file FILE (the server writes DATA_DIR/admin.token on first \
             start), set MYOMESH_TOKEN or MYOMESH_TOKEN_FILE, or put token_file in the config file"
        )
    };
    Ok(Connection { server, token })
}

fn read_token(path: &Path) -> Result<String> {
    let t = std::fs::read_to_string(path)
        .with_context(|| format!("reading the token file {}", path.display()))?;
    let t = t.trim().to_string();
    if t.is_empty() {
        bail!("the token file {} is empty", path.display());
    }
    Ok(t)
}

fn config_path() -> PathBuf {
    if let Some(p) = std::env::var_os("MYOMESH_CONFIG") {
        return PathBuf::from(p);
    }
    let base = std::env::var_os("XDG_CONFIG_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".config")))
        .unwrap_or_else(|| PathBuf::from(".config"));
    base.join("myomesh").join("config.toml")
}

/// The config file, or an empty one when it does not exist.
fn load_config() -> Result<(PathBuf, ConfigFile)> {
    let path = config_path();
    match std::fs::read_to_string(&path) {
        Ok(text) => {
            let c = toml::from_str(&text)
                .with_context(|| format!("the config file {} does not parse", path.display()))?;
            Ok((path, c))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok((path, ConfigFile::default())),
        Err(e) => Err(e).with_context(|| format!("reading {}", path.display())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_keys_parse() {
        let c: ConfigFile =
            toml::from_str("server = \"http://127.0.0.1:1\"\ntoken_file = \"t\"\n").unwrap();
        assert_eq!(c.server.as_deref(), Some("http://127.0.0.1:1"));
        assert!(toml::from_str::<ConfigFile>("sever = 1").is_err());
    }
}
