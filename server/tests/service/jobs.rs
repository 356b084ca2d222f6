use axum::http::{Method, StatusCode};
use myomesh_proto::api::{DryRun, JobInfo, JobList, JobState};
use serde_json::json;

use crate::common::*;

#[tokio::test]
async fn spec_errors_name_field_value_and_range() {
    let h = Harness::new();
    let s = h.surface(ALICE).await;
    let cases = [
        (json!({"surface": s.id, "mesh": {"gird": 7}}), "mesh.gird"),
        (json!({"surface": s.id, "mesh": {"grid": 2}}), "mesh.grid"),
        (json!({"surface": s.id, "mesh": {"slices": "many"}}), "mesh.slices"),
        (json!({"surface": s.id, "fibers": {"fibers": 8}}), "fibers.fibers"),
        (json!({"surface": s.id, "bogus": true}), "bogus"),
    ];
    for (spec, field) in cases {
        let r = h.post_json("/v1/jobs", ALICE, &spec).await;
        assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY, "{spec}");
        let e = r.error();
        assert_eq!(e.code, "invalid_spec");
        assert_eq!(e.fields[0].field, field, "{e:?}");
        assert!(!e.fields[0].allowed.is_empty());
    }
    let r = h.post_json("/v1/jobs", ALICE, &json!({"surface": s.id, "mesh": {"grid": 2}})).await;
    let f = &r.error().fields[0];
    assert_eq!((f.value.as_str(), f.allowed.as_str()), ("2", "an integer in [3, 2001]"));
    // Not JSON at all: 400.
    let r = h.call(Method::POST, "/v1/jobs", Some(ALICE), &[], "{nope").await;
    assert_eq!(r.code(), "bad_request");
    // An unknown surface: 404 naming the field.
    let r = h.post_json("/v1/jobs", ALICE, &json!({"surface": "nope"})).await;
    assert_eq!((r.status, r.error().fields[0].field.as_str()), (StatusCode::NOT_FOUND, "surface"));
    assert!(
        h.get("/v1/jobs", ALICE).await.json::<JobList>().jobs.is_empty(),
        "nothing was created"
    );
}

#[tokio::test]
async fn dry_runs_resolve_and_estimate_and_too_large_jobs_are_refused() {
    let h = Harness::new();
    let s = h.surface(ALICE).await;
    let spec = json!({"surface": s.id, "fibers": {"algorithm": "parallel", "level": 1}});
    let r = h.post_json("/v1/jobs?dry_run=true", ALICE, &spec).await;
    assert_eq!(r.status, StatusCode::OK, "{r:?}");
    let d: DryRun = r.json();
    assert_eq!((d.estimate.ranks, d.estimate.fibers_with_boundary), (8, 17));
    assert!(d.spec.output.timestamp.is_some() && d.estimate.output_bytes > 0);
    assert!(
        h.get("/v1/jobs", ALICE).await.json::<JobList>().jobs.is_empty(),
        "a dry run creates nothing"
    );
    // 8^3 = 512 ranks > max_ranks 64.
    let big = json!({"surface": s.id, "fibers": {"algorithm": "parallel", "level": 3}});
    let r = h.post_json("/v1/jobs", ALICE, &big).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    let e = r.error();
    assert_eq!((e.code.as_str(), e.fields[0].field.as_str()), ("too_large", "fibers.level"));
    assert!(e.fields[0].allowed.contains("512"), "{e:?}");
}

#[tokio::test]
async fn queued_jobs_per_user_are_limited() {
    let h = Harness::with(|c| {
        c.max_queued_per_user = 2;
        c.retry_after_seconds = 7;
    });
    let s = h.surface(ALICE).await;
    h.job(ALICE, &s.id).await;
    h.job(ALICE, &s.id).await;
    let r = h.post_json("/v1/jobs", ALICE, &json!({"surface": s.id})).await;
    assert_eq!((r.status, r.code().as_str()), (StatusCode::TOO_MANY_REQUESTS, "too_many_jobs"));
    assert_eq!(r.headers["retry-after"], "7");
    // Bob is not limited by Alice's jobs.
    let b = h.surface(BOB).await;
    h.job(BOB, &b.id).await;
}

#[tokio::test]
async fn idempotency_keys() {
    let h = Harness::new();
    let s = h.surface(ALICE).await;
    let body = json!({"surface": s.id}).to_string();
    let post = |b: String, key: &'static str| {
        let h = &h;
        async move {
            h.call(Method::POST, "/v1/jobs", Some(ALICE), &[("idempotency-key", key)], b).await
        }
    };
    let first = post(body.clone(), "k1").await;
    assert_eq!(first.status, StatusCode::CREATED);
    let again = post(body.clone(), "k1").await;
    assert_eq!(again.status, StatusCode::OK);
    assert_eq!(again.json::<JobInfo>().id, first.json::<JobInfo>().id);
    let other = post(json!({"surface": s.id, "mesh": {"slices": 5}}).to_string(), "k1").await;
    assert_eq!(
        (other.status, other.code().as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, "idempotency_mismatch")
    );
    // A creation with the key still in progress: 409.
    h.state.creating.lock().unwrap().insert(("alice".into(), "k2".into()));
    let busy = post(body.clone(), "k2").await;
    assert_eq!(
        (busy.status, busy.code().as_str()),
        (StatusCode::CONFLICT, "idempotency_in_progress")
    );
    h.state.creating.lock().unwrap().clear();
    assert_eq!(post(body, "k2").await.status, StatusCode::CREATED);
    // Keys are per user.
    let b = h.surface(BOB).await;
    let r = h
        .call(
            Method::POST,
            "/v1/jobs",
            Some(BOB),
            &[("idempotency-key", "k1")],
            json!({"surface": b.id}).to_string(),
        )
        .await;
    assert_eq!(r.status, StatusCode::CREATED);
}

#[tokio::test]
async fn jobs_are_listed_newest_first_with_paging_and_state_filter() {
    let h = Harness::new();
    let s = h.surface(ALICE).await;
    let mut ids = Vec::new();
    for _ in 0..5 {
        ids.push(h.job(ALICE, &s.id).await.id);
    }
    let cancelled = &ids[1].clone();
    let r = h.call(Method::DELETE, &format!("/v1/jobs/{cancelled}"), Some(ALICE), &[], "").await;
    assert_eq!(r.json::<JobInfo>().state, JobState::Cancelled);
    let mut seen = Vec::new();
    let mut uri = "/v1/jobs?limit=2".to_string();
    loop {
        let page: JobList = h.get(&uri, ALICE).await.json();
        seen.extend(page.jobs.iter().map(|j| j.id.clone()));
        match page.next_cursor {
            Some(c) => uri = format!("/v1/jobs?limit=2&cursor={c}"),
            None => break,
        }
    }
    ids.reverse();
    assert_eq!(seen, ids);
    let q: JobList = h.get("/v1/jobs?state=cancelled", ALICE).await.json();
    assert_eq!(q.jobs.iter().map(|j| &j.id).collect::<Vec<_>>(), [cancelled]);
    assert_eq!(h.get("/v1/jobs?state=bogus", ALICE).await.code(), "bad_request");
    // Cancelling twice: 409.
    let r = h.call(Method::DELETE, &format!("/v1/jobs/{cancelled}"), Some(ALICE), &[], "").await;
    assert_eq!((r.status, r.code().as_str()), (StatusCode::CONFLICT, "conflict"));
}
