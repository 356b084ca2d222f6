//! The job-spec parser, the validator and the resource estimate on mutated JSON.

use crate::mutate::{Rng, fuzz};
use myomesh_proto::spec::{FiberSpec, JobSpec, LayersSpec, SplineSpec};
use std::time::Duration;

fn seeds() -> Vec<Vec<u8>> {
    let mut full = JobSpec::new("muscle.stl");
    full.fibers = Some(FiberSpec::default());
    full.spline = Some(SplineSpec::default());
    full.layers = Some(LayersSpec { distal: Some([10.0, 40.0]), ..LayersSpec::default() });
    full.output.timestamp = Some(0);
    let mut extremes = full.clone();
    extremes.mesh.grid = 2001;
    extremes.mesh.slices = 100_000;
    extremes.mesh.points_per_ring = 100_000;
    if let Some(f) = extremes.fibers.as_mut() {
        f.fibers = 4097;
        f.refinement = 16;
    }
    vec![
        full.to_json().into_bytes(),
        extremes.to_json().into_bytes(),
        br#"{"surface": "a.stl", "mesh": {"grid": 7, "points_per_ring": 24}}"#.to_vec(),
        br#"{"surface": "a.stl", "fibers": {"fibers": 1025, "step": 1e-300, "element_length": 1e-300}}"#.to_vec(),
    ]
}

/// Values that sit on the edges of the validator's ranges and of the number types.
const NUMBERS: [&str; 22] = [
    "-1",
    "0",
    "1",
    "2",
    "3",
    "7",
    "8",
    "9",
    "1025",
    "2001",
    "4097",
    "4098",
    "16",
    "17",
    "100000",
    "100001",
    "1e308",
    "-1e308",
    "1e-320",
    "18446744073709551615",
    "-0",
    "0.5",
];

/// Replaces one to three numbers of the JSON text by edge values (structure-aware: most
/// byte mutations only exercise the JSON syntax errors).
fn numbers(input: &[u8], rng: &mut Rng) -> Vec<u8> {
    let text = String::from_utf8_lossy(input).into_owned();
    let spans: Vec<(usize, usize)> = {
        let b = text.as_bytes();
        let mut v = Vec::new();
        let mut i = 0;
        while i < b.len() {
            if b[i].is_ascii_digit()
                || (b[i] == b'-' && i + 1 < b.len() && b[i + 1].is_ascii_digit())
            {
                let start = i;
                i += 1;
                while i < b.len() && (b[i].is_ascii_digit() || b"._eE+-".contains(&b[i])) {
                    i += 1;
                }
                v.push((start, i));
            } else {
                i += 1;
            }
        }
        v
    };
    if spans.is_empty() {
        return input.to_vec();
    }
    let mut out = text;
    for _ in 0..1 + rng.below(3) {
        let (a, b) = spans[rng.below(spans.len())];
        if b <= out.len() && out.is_char_boundary(a) && out.is_char_boundary(b) {
            out.replace_range(a..b, NUMBERS[rng.below(NUMBERS.len())]);
            break;
        }
    }
    out.into_bytes()
}

/// Parses, validates and (if valid) estimates: errors are fine, panics are not.
pub fn parse_validate_estimate(bytes: &[u8]) {
    let Ok(text) = std::str::from_utf8(bytes) else { return };
    let Ok(spec) = JobSpec::from_json(text) else { return };
    if spec.validate().is_ok() {
        let e = myomesh_proto::estimate::estimate(&spec);
        assert!(e.seconds.is_finite() || e.seconds == f64::INFINITY);
        let _ = myomesh_proto::estimate::with_surface(&spec, usize::MAX / 2);
    }
    let _ = spec.to_json();
}

#[test]
fn job_spec_parser_never_panics() {
    let (cases, found) = fuzz(
        &seeds(),
        2_000_000,
        Duration::from_millis(2500),
        17,
        Some(&numbers),
        &parse_validate_estimate,
    );
    if let Some((input, msg)) = found {
        panic!(
            "the job-spec path panicked after {cases} cases: {msg}\ninput: {}",
            String::from_utf8_lossy(&input)
        );
    }
    assert!(cases > 1000, "only {cases} cases ran");
}
