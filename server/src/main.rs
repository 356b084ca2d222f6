//! `myomesh-server`: reads the config, opens the data dir, binds, serves until SIGTERM or
//! SIGINT (in-flight requests finish; SSE streams and long polls end), and runs the local
//! pool when asked. Scripts depend on the command line:
//! `myomesh-server --listen 127.0.0.1:PORT --data DIR [--config FILE] [--local-pool N]`.

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use myomesh_server::auth::{Tokens, hash_token, token_file};
use myomesh_server::config::{Config, Role};
use myomesh_server::local_pool::{LocalPoolParams, supervise};
use myomesh_server::{AppState, app};
use tracing_subscriber::EnvFilter;

/// The myomesh HTTP service.
#[derive(Debug, Parser)]
#[command(name = "myomesh-server", version)]
struct Args {
    /// Address to listen on (default 127.0.0.1:8080, or the config's `listen`).
    #[arg(long)]
    listen: Option<SocketAddr>,
    /// Data directory (default ./myomesh-data, or the config's `data`).
    #[arg(long)]
    data: Option<PathBuf>,
    /// TOML config file (tokens, limits, timings).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Start a local pool of N ranks under mpirun.
    #[arg(long)]
    local_pool: Option<usize>,
}

fn main() -> anyhow::Result<()> {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    if std::env::var("MYOMESH_LOG").is_ok_and(|v| v == "json") {
        tracing_subscriber::fmt().with_env_filter(filter).json().init();
    } else {
        tracing_subscriber::fmt().with_env_filter(filter).init();
    }
    let args = Args::parse();
    let mut config = match &args.config {
        Some(path) => Config::load(path)?,
        None => Config::default(),
    };
    if let Some(l) = args.listen {
        config.listen = l;
    }
    if let Some(d) = args.data {
        config.data = d;
    }
    if let Some(n) = args.local_pool {
        config.local_pool = n;
    }
    let runtime = tokio::runtime::Runtime::new()?;
    runtime.block_on(serve(config))
}

async fn serve(config: Config) -> anyhow::Result<()> {
    std::fs::create_dir_all(&config.data)
        .with_context(|| format!("cannot create the data dir {}", config.data.display()))?;
    let mut tokens = Tokens::from_config(&config.tokens);
    if tokens.is_empty() {
        let path = config.data.join("admin.token");
        let token =
            token_file(&path).with_context(|| format!("cannot write {}", path.display()))?;
        tokens.add_hash(hash_token(&token), "admin", Role::Admin);
        println!("myomesh-server: no tokens configured; the admin token is in {}", path.display());
    }
    let worker_token = config.data.join("worker.token");
    if config.local_pool > 0 {
        let token = token_file(&worker_token)
            .with_context(|| format!("cannot write {}", worker_token.display()))?;
        tokens.add_hash(hash_token(&token), "local-pool", Role::Worker);
    }
    let listener = tokio::net::TcpListener::bind(config.listen)
        .await
        .with_context(|| format!("cannot listen on {}", config.listen))?;
    let addr = listener.local_addr()?;
    let local_pool = config.local_pool;
    let state = AppState::open(config, tokens)?;
    println!("myomesh-server: listening on http://{addr}");
    tracing::info!(%addr, data = %state.config.data.display(), "serving");
    let sweeper = state.spawn_sweeper();
    let autoscale = match state.config.autoscale.clone() {
        Some(cfg) if cfg.enabled => Some(myomesh_server::autoscale::spawn(state.clone(), cfg)),
        _ => None,
    };
    // The local pool stops first (it may still report to the server), then the server.
    let (stop_pool, pool_stopped) = tokio::sync::oneshot::channel::<()>();
    let pool = (local_pool > 0).then(|| {
        let ip = match addr.ip() {
            IpAddr::V4(v) if v.is_unspecified() => IpAddr::V4(Ipv4Addr::LOCALHOST),
            ip => ip,
        };
        let params = LocalPoolParams {
            ranks: local_pool,
            server: format!("http://{}", SocketAddr::new(ip, addr.port())),
            token_file: worker_token.clone(),
        };
        tokio::spawn(supervise(params, async move {
            let _ = pool_stopped.await;
        }))
    });
    let signal_state = state.clone();
    axum::serve(listener, app(state.clone()))
        .with_graceful_shutdown(async move {
            wait_for_signal().await;
            tracing::info!(
                "shutting down: stopping the local pool, then finishing in-flight requests"
            );
            let _ = stop_pool.send(());
            if let Some(pool) = pool {
                let _ = pool.await;
            }
            signal_state.begin_shutdown();
        })
        .await?;
    let _ = sweeper.await;
    if let Some(a) = autoscale {
        let _ = a.await;
    }
    tracing::info!("stopped");
    Ok(())
}

async fn wait_for_signal() {
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .expect("a SIGTERM handler can be installed");
    tokio::select! {
        _ = term.recv() => {}
        _ = tokio::signal::ctrl_c() => {}
    }
}
