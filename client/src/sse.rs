//! Server-Sent Events: a small incremental parser of the `text/event-stream` format (the
//! WHATWG rules: `id:`, `event:`, `data:`, `retry:`, comments, any line ending) and the
//! [`EventStream`] of a job's [`JobEvent`]s that reconnects by itself with `Last-Event-ID`.

use crate::{Client, ClientError};
use myomesh_proto::api::{EventKind, JobEvent};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// One dispatched event of the stream.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct SseEvent {
    /// The `id:` field of this event, if it had one.
    pub id: Option<String>,
    /// The `event:` field (`None`: the default type `message`).
    pub event: Option<String>,
    /// The `data:` lines joined by `\n`.
    pub data: String,
    /// A `retry:` field (milliseconds) seen in this event.
    pub retry: Option<u64>,
}

/// Incremental parser: feed it the bytes as they arrive, in chunks of any size (a chunk may
/// end in the middle of a line, of a UTF-8 character or between `\r` and `\n`).
#[derive(Debug, Default)]
pub struct SseParser {
    line: Vec<u8>,
    /// The previous byte was `\r`: a `\n` right after it belongs to the same line ending.
    after_cr: bool,
    /// The first line has been seen (a UTF-8 BOM is only skipped there).
    started: bool,
    current: SseEvent,
    has_data: bool,
}

impl SseParser {
    pub fn new() -> SseParser {
        SseParser::default()
    }

    /// Parses `chunk` and appends every event it completes to `out`.
    pub fn feed(&mut self, chunk: &[u8], out: &mut Vec<SseEvent>) {
        for &b in chunk {
            if self.after_cr {
                self.after_cr = false;
                if b == b'\n' {
                    continue;
                }
            }
            match b {
                b'\r' => {
                    self.after_cr = true;
                    self.end_line(out);
                }
                b'\n' => self.end_line(out),
                _ => self.line.push(b),
            }
        }
    }

    fn end_line(&mut self, out: &mut Vec<SseEvent>) {
        let mut bytes = std::mem::take(&mut self.line);
        if !self.started {
            self.started = true;
            if bytes.starts_with(&[0xEF, 0xBB, 0xBF]) {
                bytes.drain(..3);
            }
        }
        let line = String::from_utf8_lossy(&bytes);
        if line.is_empty() {
            self.dispatch(out);
            return;
        }
        if line.starts_with(':') {
            return; // a comment: the server's keep-alive
        }
        let (field, value) = match line.split_once(':') {
            Some((f, v)) => (f, v.strip_prefix(' ').unwrap_or(v)),
            None => (line.as_ref(), ""),
        };
        match field {
            "event" => self.current.event = Some(value.to_string()),
            "data" => {
                if self.has_data {
                    self.current.data.push('\n');
                }
                self.current.data.push_str(value);
                self.has_data = true;
            }
            "id" if !value.contains('\0') => self.current.id = Some(value.to_string()),
            "retry" if !value.is_empty() && value.bytes().all(|c| c.is_ascii_digit()) => {
                self.current.retry = value.parse().ok();
            }
            _ => {}
        }
    }

    fn dispatch(&mut self, out: &mut Vec<SseEvent>) {
        let ev = std::mem::take(&mut self.current);
        // An event without data is not dispatched, but its id and retry still count.
        if self.has_data || ev.id.is_some() || ev.retry.is_some() {
            out.push(ev);
        }
        self.has_data = false;
    }
}

/// How [`EventStream`] reconnects.
#[derive(Debug, Clone)]
pub struct Reconnect {
    /// First wait after a broken connection; doubled after every failed attempt.
    pub initial_delay: Duration,
    /// Longest wait between attempts.
    pub max_delay: Duration,
    /// Give up (and yield the error) when no connection succeeded for this long.
    pub give_up_after: Duration,
}

impl Default for Reconnect {
    fn default() -> Self {
        Reconnect {
            initial_delay: Duration::from_millis(250),
            max_delay: Duration::from_secs(5),
            give_up_after: Duration::from_secs(300),
        }
    }
}

/// A job's events, in order, without duplicates, across reconnects. Ends (`None`) after the
/// event that puts the job in a final state, or when the job is found final after a
/// reconnect.
#[derive(Debug)]
pub struct EventStream {
    client: Client,
    job_id: String,
    last_id: Option<u64>,
    response: Option<reqwest::Response>,
    parser: SseParser,
    queue: VecDeque<Result<JobEvent, ClientError>>,
    finished: bool,
    policy: Reconnect,
    delay: Duration,
    failing_since: Option<Instant>,
    connected_once: bool,
    reconnects: u32,
}

impl EventStream {
    pub(crate) fn new(client: Client, job_id: &str, after: Option<u64>) -> EventStream {
        let policy = Reconnect::default();
        EventStream {
            client,
            job_id: job_id.to_string(),
            last_id: after,
            response: None,
            parser: SseParser::new(),
            queue: VecDeque::new(),
            finished: false,
            delay: policy.initial_delay,
            policy,
            failing_since: None,
            connected_once: false,
            reconnects: 0,
        }
    }

    /// Replaces the reconnect policy.
    pub fn with_reconnect(mut self, policy: Reconnect) -> EventStream {
        self.delay = policy.initial_delay;
        self.policy = policy;
        self
    }

    /// The id of the last event yielded (what a new stream would pass as `Last-Event-ID`).
    pub fn last_event_id(&self) -> Option<u64> {
        self.last_id
    }

    /// How many times the stream has reconnected so far.
    pub fn reconnects(&self) -> u32 {
        self.reconnects
    }

    /// The next event; `None` once the job is final. An `Err` that is not retryable (the job
    /// does not exist, a bad token) or a server that stayed away longer than
    /// [`Reconnect::give_up_after`] ends the stream after it is yielded. An event whose data
    /// does not parse is yielded as an `Err` and the stream goes on.
    pub async fn next(&mut self) -> Option<Result<JobEvent, ClientError>> {
        loop {
            if let Some(item) = self.queue.pop_front() {
                if let Ok(ev) = &item {
                    if matches!(&ev.kind, EventKind::State { state, .. } if state.is_final()) {
                        self.finished = true;
                        self.response = None;
                    }
                }
                return Some(item);
            }
            if self.finished {
                return None;
            }
            if self.response.is_none() {
                if let Err(e) = self.connect().await {
                    if let Some(e) = self.retry_or_fail(e).await {
                        self.finished = true;
                        return Some(Err(e));
                    }
                    continue;
                }
            }
            let resp = self.response.as_mut().expect("connected above");
            match resp.chunk().await {
                Ok(Some(bytes)) => self.take(&bytes),
                Ok(None) => {
                    // The server closed the stream without a final state: after a restart, or
                    // because the job was already final before `last_id`. Ask which.
                    self.response = None;
                    match self.client.get_job(&self.job_id).await {
                        Ok(job) if job.state.is_final() => self.finished = true,
                        Ok(_) => self.wait().await,
                        Err(e) => {
                            if let Some(e) = self.retry_or_fail(e).await {
                                self.finished = true;
                                return Some(Err(e));
                            }
                        }
                    }
                }
                Err(source) => {
                    self.response = None;
                    let e = ClientError::Connection { url: self.client.url("events"), source };
                    if let Some(e) = self.retry_or_fail(e).await {
                        self.finished = true;
                        return Some(Err(e));
                    }
                }
            }
        }
    }

    async fn connect(&mut self) -> Result<(), ClientError> {
        let resp = self.client.open_events(&self.job_id, self.last_id).await?;
        if self.connected_once {
            self.reconnects += 1;
        }
        self.connected_once = true;
        self.response = Some(resp);
        self.parser = SseParser::new();
        self.failing_since = None;
        self.delay = self.policy.initial_delay;
        Ok(())
    }

    /// Waits before the next attempt, or hands the error back when it is final.
    async fn retry_or_fail(&mut self, e: ClientError) -> Option<ClientError> {
        if !e.is_retryable() {
            return Some(e);
        }
        let since = *self.failing_since.get_or_insert_with(Instant::now);
        if since.elapsed() >= self.policy.give_up_after {
            return Some(e);
        }
        self.wait().await;
        None
    }

    async fn wait(&mut self) {
        tokio::time::sleep(self.delay).await;
        self.delay = (self.delay * 2).min(self.policy.max_delay);
    }

    fn take(&mut self, bytes: &[u8]) {
        let mut events = Vec::new();
        self.parser.feed(bytes, &mut events);
        for ev in events {
            if let Some(ms) = ev.retry {
                self.policy.initial_delay = Duration::from_millis(ms.clamp(10, 60_000));
            }
            if ev.data.is_empty() {
                continue;
            }
            match serde_json::from_str::<JobEvent>(&ev.data) {
                Ok(job_event) => {
                    if self.last_id.is_some_and(|last| job_event.id <= last) {
                        continue; // replayed twice around a reconnect
                    }
                    self.last_id = Some(job_event.id);
                    self.queue.push_back(Ok(job_event));
                }
                Err(e) => {
                    if let Some(id) = ev.id.as_deref().and_then(|s| s.parse().ok()) {
                        self.last_id = Some(id);
                    }
                    self.queue.push_back(Err(ClientError::Protocol {
                        url: self.client.url(&format!("v1/jobs/{}/events", self.job_id)),
                        status: 200,
                        message: format!("event {:?} does not parse: {e}", ev.event),
                    }));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(chunks: &[&[u8]]) -> Vec<SseEvent> {
        let mut p = SseParser::new();
        let mut out = Vec::new();
        for c in chunks {
            p.feed(c, &mut out);
        }
        out
    }

    fn ev(id: Option<&str>, event: Option<&str>, data: &str) -> SseEvent {
        SseEvent {
            id: id.map(String::from),
            event: event.map(String::from),
            data: data.to_string(),
            retry: None,
        }
    }

    #[test]
    fn fields_comments_and_multiline_data() {
        let out = parse(&[b": keep-alive\n\nid: 7\nevent: state\ndata: {\"a\":\ndata:1}\n\n"]);
        assert_eq!(out, [ev(Some("7"), Some("state"), "{\"a\":\n1}")]);
    }

    #[test]
    fn every_line_ending_and_any_chunking() {
        let text = "\u{feff}id: 1\r\ndata: x\r\n\r\nid:2\rdata:  y\r\rdata\n\n";
        let want = [ev(Some("1"), None, "x"), ev(Some("2"), None, " y"), ev(None, None, "")];
        assert_eq!(parse(&[text.as_bytes()]), want);
        // One byte at a time: splits inside "\r\n", inside the BOM and inside every field.
        let bytes: Vec<&[u8]> = text.as_bytes().chunks(1).collect();
        assert_eq!(parse(&bytes), want);
    }

    #[test]
    fn incomplete_events_wait_for_the_blank_line() {
        let mut p = SseParser::new();
        let mut out = Vec::new();
        p.feed(b"id: 3\ndata: partial", &mut out);
        assert!(out.is_empty());
        p.feed(b"\n\n", &mut out);
        assert_eq!(out, [ev(Some("3"), None, "partial")]);
    }

    #[test]
    fn retry_and_unknown_fields() {
        let out = parse(&[b"retry: 1500\nfoo: bar\nretry: x\n\n"]);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].retry, Some(1500));
        assert_eq!(out[0].data, "");
        // Ids with NUL are ignored; a lone comment dispatches nothing.
        assert_eq!(parse(&[b"id: a\0b\n\n:only\n\n"]), Vec::<SseEvent>::new());
    }
}
