//! Every input the fuzzer found a panic with, kept by name.

use crate::spec::parse_validate_estimate;
use crate::stl::read_and_build;

/// Sanity: the seeds themselves pass.
#[test]
fn seeds_pass() {
    read_and_build(b"solid x\nendsolid x\n");
    parse_validate_estimate(br#"{"surface": "a.stl"}"#);
}

/// Found by `job_spec_parser_never_panics`: `fibers.fine` = u64::MAX made `fine + 1` wrap to 0
/// and the validator divided by it.
#[test]
fn fine_of_u64_max_is_refused_not_divided_by_zero() {
    let text = r#"{"surface": "a.stl", "fibers": {"fibers": 9, "fine": 18446744073709551615}}"#;
    parse_validate_estimate(text.as_bytes());
    let spec = myomesh_proto::spec::JobSpec::from_json(text).unwrap();
    let err = spec.validate().unwrap_err();
    assert_eq!(err.errors[0].field, "fibers.fine");
}
