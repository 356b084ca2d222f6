//! `GET /v1/jobs/{id}/events`: the job's events as Server-Sent Events.
//!
//! Every event carries `id:` (increasing per job), `event:` (the kind) and `data:` (the
//! `JobEvent` JSON). `Last-Event-ID` (or `?last_event_id=`) replays what came after it. The
//! stream reads the event log from SQLite, then waits for the scheduler's notice that the job
//! has new events; it ends after the event that makes the job final (at once if that was
//! already sent), or when the server shuts down. Keep-alive comments every
//! `sse_keepalive_seconds`.

use std::collections::{HashMap, VecDeque};
use std::convert::Infallible;
use std::time::Duration;

use axum::extract::{Path, Query, State};
use axum::http::HeaderMap;
use axum::response::sse::{Event, KeepAlive, Sse};
use futures_util::Stream;
use myomesh_proto::api::{ErrorBody, EventKind, JobEvent};
use tokio::sync::broadcast;

use crate::api::jobs::visible_job;
use crate::app::AppState;
use crate::auth::UserAuth;
use crate::error::ApiError;
use crate::store::queries as q;

/// Events read from the store at a time.
const BATCH: usize = 500;

#[utoipa::path(get, path = "/v1/jobs/{id}/events", tag = "jobs",
    params(("id" = String, Path), ("Last-Event-ID" = Option<u64>, Header, description = "replay the events after this id"), ("last_event_id" = Option<u64>, Query)),
    responses((status = 200, description = "text/event-stream of JobEvent (`id:`, `event:` = type, `data:` = JSON)", body = JobEvent, content_type = "text/event-stream"),
        (status = 404, description = "no such job", body = ErrorBody), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn stream(
    State(state): State<AppState>,
    UserAuth(who): UserAuth,
    Path(id): Path<String>,
    Query(query): Query<HashMap<String, String>>,
    headers: HeaderMap,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    visible_job(&state, &who, &id).await?;
    let last = headers
        .get("last-event-id")
        .and_then(|v| v.to_str().ok())
        .map(str::to_string)
        .or_else(|| query.get("last_event_id").cloned());
    let after = match last {
        Some(s) => s
            .trim()
            .parse::<u64>()
            .map_err(|_| ApiError::bad_request("Last-Event-ID must be an event id"))?,
        None => 0,
    };
    let keepalive = Duration::from_secs_f64(state.config.sse_keepalive_seconds);
    // Subscribe before the first read, so that no notice falls between the two.
    let cursor = Cursor {
        rx: state.scheduler.events.subscribe(),
        state,
        job: id,
        after,
        buffer: VecDeque::new(),
        done: false,
    };
    let events = futures_util::stream::unfold(cursor, |mut c| async move {
        let event = c.next().await?;
        let sse = Event::default()
            .id(event.id.to_string())
            .event(event.kind.name())
            .data(serde_json::to_string(&event).expect("an event always serializes"));
        Some((Ok(sse), c))
    });
    Ok(Sse::new(events).keep_alive(KeepAlive::new().interval(keepalive)))
}

struct Cursor {
    state: AppState,
    rx: broadcast::Receiver<String>,
    job: String,
    after: u64,
    buffer: VecDeque<JobEvent>,
    done: bool,
}

fn is_final(e: &JobEvent) -> bool {
    matches!(e.kind, EventKind::State { state, .. } if state.is_final())
}

impl Cursor {
    /// The next event, or `None` when the stream ends.
    async fn next(&mut self) -> Option<JobEvent> {
        loop {
            if let Some(e) = self.buffer.pop_front() {
                self.after = e.id;
                self.done = is_final(&e);
                return Some(e);
            }
            if self.done || self.state.is_shutting_down() {
                return None;
            }
            let (job, after) = (self.job.clone(), self.after);
            let read = self
                .state
                .scheduler
                .store()
                .call(move |c| {
                    let events = q::events_after(c, &job, after, BATCH)?;
                    let finished = q::job(c, &job)?.is_none_or(|j| j.info.state.is_final());
                    Ok((events, finished))
                })
                .await;
            let Ok((events, finished)) = read else { return None };
            if !events.is_empty() {
                self.buffer.extend(events);
                continue;
            }
            if finished {
                return None; // the final event was sent before (Last-Event-ID past it)
            }
            if !self.wait().await {
                return None;
            }
        }
    }

    /// Waits for a notice about this job; false on shutdown.
    async fn wait(&mut self) -> bool {
        let stop = self.state.shutdown_signal();
        tokio::pin!(stop);
        loop {
            tokio::select! {
                _ = &mut stop => return false,
                msg = self.rx.recv() => match msg {
                    Ok(job) if job == self.job => return true,
                    Ok(_) => {}
                    Err(broadcast::error::RecvError::Lagged(_)) => return true,
                    Err(broadcast::error::RecvError::Closed) => return false,
                },
            }
        }
    }
}
