use axum::http::{Method, StatusCode};
use myomesh_proto::api::SurfaceInfo;

use crate::common::*;

#[tokio::test]
async fn a_good_surface_is_accepted_once_per_user() {
    let h = Harness::new();
    let stl = tube_stl();
    let r = h.call(Method::POST, "/v1/surfaces", Some(ALICE), &[], stl.clone()).await;
    assert_eq!(r.status, StatusCode::CREATED, "{r:?}");
    let s: SurfaceInfo = r.json();
    assert_eq!(
        (s.sha256.clone(), s.bytes, s.triangles),
        (sha(&stl), stl.len() as u64, 16 * 8 * 2 + 32)
    );
    assert!(s.closed);
    let [lo, hi] = s.single_loop_z.unwrap();
    assert!(lo < hi && lo >= s.bounding_box[0][2] && hi <= s.bounding_box[1][2]);
    // Again: the same id, 200.
    let again = h.call(Method::POST, "/v1/surfaces", Some(ALICE), &[], stl.clone()).await;
    assert_eq!(again.status, StatusCode::OK);
    assert_eq!(again.json::<SurfaceInfo>().id, s.id);
    // Another user gets their own surface; the bytes are stored once.
    let bob = h.call(Method::POST, "/v1/surfaces", Some(BOB), &[], stl).await;
    assert_eq!(bob.status, StatusCode::CREATED);
    assert_ne!(bob.json::<SurfaceInfo>().id, s.id);
    assert_eq!(std::fs::read_dir(h.data().join("surfaces")).unwrap().count(), 1);
    assert_eq!(h.get(&format!("/v1/surfaces/{}", s.id), ALICE).await.json::<SurfaceInfo>(), s);
    assert_eq!(h.get(&format!("/v1/surfaces/{}", s.id), BOB).await.status, StatusCode::NOT_FOUND);
    assert_eq!(h.temp_files(), 0);
}

#[tokio::test]
async fn multipart_uploads_work() {
    let h = Harness::new();
    let stl = tube_stl();
    let boundary = "XyZbOuNdArY";
    let mut body = format!(
        "--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"m.stl\"\r\nContent-Type: application/octet-stream\r\n\r\n"
    )
    .into_bytes();
    body.extend_from_slice(&stl);
    body.extend_from_slice(format!("\r\n--{boundary}--\r\n").as_bytes());
    let ct = format!("multipart/form-data; boundary={boundary}");
    let r = h.call(Method::POST, "/v1/surfaces", Some(ALICE), &[("content-type", &ct)], body).await;
    assert_eq!(r.status, StatusCode::CREATED, "{r:?}");
    assert_eq!(r.json::<SurfaceInfo>().sha256, sha(&stl));
}

#[tokio::test]
async fn bad_bodies_are_refused_and_leave_nothing_behind() {
    let h = Harness::with(|c| c.max_upload_bytes = 20_000);
    let stl = tube_stl();
    assert!(stl.len() < 20_000);
    let mut truncated = stl.clone();
    truncated.truncate(stl.len() - 20);
    let mut open = stl.clone();
    let n = u32::from_le_bytes(open[80..84].try_into().unwrap()) - 1;
    open.truncate(open.len() - 50);
    open[80..84].copy_from_slice(&n.to_le_bytes());
    let png = b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR".to_vec();
    let cases: Vec<(&str, Vec<u8>, StatusCode, &str)> = vec![
        (
            "garbage",
            b"solid x\nfacet normal 0 0 1\n banana\n".to_vec(),
            StatusCode::BAD_REQUEST,
            "invalid_stl",
        ),
        ("empty", Vec::new(), StatusCode::BAD_REQUEST, "bad_request"),
        ("truncated", truncated, StatusCode::BAD_REQUEST, "invalid_stl"),
        ("oversized", vec![b' '; 25_000], StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large"),
        ("not stl", png, StatusCode::BAD_REQUEST, "invalid_stl"),
        ("open", open.clone(), StatusCode::UNPROCESSABLE_ENTITY, "unsuitable_surface"),
    ];
    for (what, body, status, code) in cases {
        let r = h.call(Method::POST, "/v1/surfaces", Some(ALICE), &[], body).await;
        assert_eq!((r.status, r.code().as_str()), (status, code), "{what}: {r:?}");
        if what == "truncated" {
            assert!(r.error().message.contains("byte"), "where it broke: {r:?}");
        }
        assert_eq!(h.temp_files(), 0, "{what}");
        assert_eq!(std::fs::read_dir(h.data().join("surfaces")).unwrap().count(), 0, "{what}");
    }
    // An open surface is accepted on request (to be repaired by the job).
    let r = h.call(Method::POST, "/v1/surfaces?allow_open=true", Some(ALICE), &[], open).await;
    assert_eq!(r.status, StatusCode::CREATED, "{r:?}");
    assert!(!r.json::<SurfaceInfo>().closed);
}
