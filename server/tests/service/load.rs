//! A bounded loopback load check (ignored by default; the client crate has the full
//! benchmark): `cargo test --release -p myomesh-server --test service load -- --ignored --nocapture`.

use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::json;

use crate::common::*;

const POLLERS: usize = 200;
const SUBSCRIBERS: usize = 50;
const SECONDS: f64 = 5.0;

/// Pause of each poller between two requests, ms (`MYOMESH_LOAD_THINK_MS`, default 50; 0 is
/// a closed loop that measures saturation rather than latency).
fn think() -> Duration {
    let ms = std::env::var("MYOMESH_LOAD_THINK_MS").ok().and_then(|v| v.parse().ok()).unwrap_or(50);
    Duration::from_millis(ms)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "a benchmark: run with --ignored --nocapture"]
async fn status_polling_under_load() {
    let h = Harness::with(|c| c.lease_seconds = 30.0);
    let (addr, server) = serve(&h.state).await;
    let s = h.surface(ALICE).await;
    let job = h.job(ALICE, &s.id).await;
    let pool = h.register(1).await;
    let lease = h.lease(&pool, 0.0).await.unwrap();
    let url = format!("http://{addr}/v1/jobs/{}", job.id);
    let deadline = Instant::now() + Duration::from_secs_f64(SECONDS);
    let client = reqwest::Client::builder().pool_max_idle_per_host(POLLERS).build().unwrap();
    // A busy pool: a progress event every 20 ms.
    let busy = {
        let h_url = format!("http://{addr}/v1/worker/leases/{}/events", lease.lease_id);
        let c = client.clone();
        tokio::spawn(async move {
            let mut n = 0u64;
            while Instant::now() < deadline {
                n += 1;
                let ev = json!({"events": [{"type": "progress", "stage": "trace", "level": null, "done": n, "total": 1000000, "percent": 1.0}]});
                c.post(&h_url).bearer_auth(WORKER).json(&ev).send().await.unwrap();
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            n
        })
    };
    let subscribers: Vec<_> = (0..SUBSCRIBERS)
        .map(|_| {
            let (c, u) = (client.clone(), format!("{url}/events"));
            tokio::spawn(async move {
                let mut s = c.get(&u).bearer_auth(ALICE).send().await.unwrap().bytes_stream();
                let mut bytes = 0usize;
                while Instant::now() < deadline {
                    match tokio::time::timeout(Duration::from_millis(200), s.next()).await {
                        Ok(Some(Ok(b))) => bytes += b.len(),
                        Ok(_) => break,
                        Err(_) => {}
                    }
                }
                bytes
            })
        })
        .collect();
    let pollers: Vec<_> = (0..POLLERS)
        .map(|_| {
            let (c, u) = (client.clone(), url.clone());
            tokio::spawn(async move {
                let mut lat = Vec::new();
                while Instant::now() < deadline {
                    let t = Instant::now();
                    let r = c.get(&u).bearer_auth(ALICE).send().await.unwrap();
                    assert_eq!(r.status(), 200);
                    r.bytes().await.unwrap();
                    lat.push(t.elapsed().as_secs_f64() * 1e3);
                    tokio::time::sleep(think()).await;
                }
                lat
            })
        })
        .collect();
    let mut all = Vec::new();
    for p in pollers {
        all.extend(p.await.unwrap());
    }
    let events = busy.await.unwrap();
    let mut sse_bytes = 0;
    for s in subscribers {
        sse_bytes += s.await.unwrap();
    }
    all.sort_by(f64::total_cmp);
    let q = |f: f64| all[((all.len() as f64 * f) as usize).min(all.len() - 1)];
    println!(
        "{POLLERS} pollers ({:?} pause), {SUBSCRIBERS} SSE subscribers, {events} progress events in {SECONDS} s: \
         {} status GETs ({:.0}/s), p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms; SSE {} bytes",
        think(),
        all.len(),
        all.len() as f64 / SECONDS,
        q(0.5),
        q(0.99),
        all[all.len() - 1],
        sse_bytes
    );
    h.state.begin_shutdown();
    server.await.unwrap();
}
