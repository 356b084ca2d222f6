//! One exit-code scheme and one error style for every command.
//!
//! | code | meaning |
//! |---|---|
//! | 0 | success |
//! | 1 | bad input or refused: an invalid option value, an unusable surface, a job that would not fit this machine's memory or disk (or `MYOMESH_MAX_MEMORY`) |
//! | 2 | usage: an unknown subcommand or flag, a value that does not parse (clap's own code) |
//! | 3 | internal or solver failure: a stage could not finish (no convergence, no streamline reached the ends), or a bug |
//! | 4 | output error: a result could not be written (permissions, a full disk) |
//! | 5 | partly failed: some rows of `study`, `fiber-study` or `bench` failed (the table says which) |
//!
//! Messages are printed once, as `error: …` on stderr, the causes joined by `: `. Command
//! messages speak flag names (`--slices 0: an integer in [2, 100000]`); `run` speaks the job
//! spec's field paths (`mesh.slices = 0: …`). Both come from the one validator,
//! [`JobSpec::validate`](myomesh_proto::spec::JobSpec::validate): [`render`] maps every field
//! path a message names to the flag of the running command, when that command has the flag.

use myomesh_proto::spec::{FieldError, SpecError};
use myomesh_worker::fiber_pipeline::FiberError;
use myomesh_worker::guard::Refusal;
use myomesh_worker::job::JobError;
use myomesh_worker::pipeline::MeshError;
use myomesh_worker::spline::SplineError;
use myomesh_worker::toolbox::ToolError;
use std::fmt;
use std::process::ExitCode;

/// The documented exit codes (see the module doc and `--help`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Code {
    Ok = 0,
    Input = 1,
    Usage = 2,
    Internal = 3,
    Output = 4,
    Partial = 5,
}

impl From<Code> for ExitCode {
    fn from(c: Code) -> ExitCode {
        ExitCode::from(c as u8)
    }
}

/// The exit-code table as `--help` prints it.
pub const HELP: &str = "Exit status:
  0  success
  1  bad input or refused: an invalid option value, an unusable surface, or a job that would
     not fit this machine's memory or disk (limit with MYOMESH_MAX_MEMORY, e.g. 8G)
  2  usage: an unknown subcommand or flag, or a value that does not parse
  3  internal or solver failure: a stage could not finish (no convergence, no streamline
     reached the ends), or a bug
  4  output error: a result could not be written (permissions, a full disk)
  5  partly failed: some rows of study, fiber-study or bench failed (the table says which)";

/// An error the binary raises itself, with its exit code.
#[derive(Debug)]
pub struct Failure {
    pub code: Code,
    pub message: String,
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Failure {}

/// Bad input found by the binary (exit 1).
pub fn input(message: impl Into<String>) -> anyhow::Error {
    Failure { code: Code::Input, message: message.into() }.into()
}

/// Some rows of a table failed (exit 5).
pub fn partial(message: impl Into<String>) -> anyhow::Error {
    Failure { code: Code::Partial, message: message.into() }.into()
}

/// An output that could not be written (exit 4).
pub fn output(message: impl Into<String>) -> anyhow::Error {
    Failure { code: Code::Output, message: message.into() }.into()
}

/// The exit code of an error: the outermost cause the scheme knows decides.
pub fn classify(e: &anyhow::Error) -> Code {
    for cause in e.chain() {
        if let Some(f) = cause.downcast_ref::<Failure>() {
            return f.code;
        }
        if let Some(j) = cause.downcast_ref::<JobError>() {
            return job_code(j);
        }
        if let Some(m) = cause.downcast_ref::<MeshError>() {
            return mesh_code(m);
        }
        if let Some(f) = cause.downcast_ref::<FiberError>() {
            return fiber_code(f);
        }
        if let Some(t) = cause.downcast_ref::<ToolError>() {
            return tool_code(t);
        }
        if let Some(f) = cause.downcast_ref::<myomesh_proto::fibers::FiberError>() {
            return fiber_file_code(f);
        }
        if let Some(s) = cause.downcast_ref::<SplineError>() {
            return spline_code(s);
        }
        if cause.is::<Refusal>()
            || cause.is::<SpecError>()
            || cause.is::<myomesh_proto::stl::StlError>()
            || cause.is::<myomesh_worker::surface::SurfaceError>()
            || cause.is::<myomesh_worker::prepare::PrepareError>()
            || cause.is::<myomesh_worker::imaging::ImagingError>()
        {
            return Code::Input;
        }
        if cause.is::<std::io::Error>() {
            return Code::Output;
        }
    }
    Code::Internal
}

fn job_code(e: &JobError) -> Code {
    match e {
        JobError::Mesh(m) => mesh_code(m),
        JobError::Fibers(f) => fiber_code(f),
        JobError::Write { .. } => Code::Output,
        JobError::Spline(s) => spline_code(s),
        JobError::Layers(_) => Code::Internal,
        _ => Code::Input,
    }
}

/// A fiber-file tool: a malformed or unsuitable input is bad input, a failed write an output
/// error.
fn tool_code(e: &ToolError) -> Code {
    match e {
        ToolError::Fiber(f) => fiber_file_code(f),
        ToolError::Io { .. } => Code::Output,
        ToolError::Input(_) => Code::Input,
    }
}

/// A fiber file that cannot be read is bad input (missing, truncated, not a fiber file); one
/// that cannot be written is an output error.
fn fiber_file_code(e: &myomesh_proto::fibers::FiberError) -> Code {
    use myomesh_proto::fibers::FiberError as F;
    match e {
        F::Io { source, .. } if source.kind() != std::io::ErrorKind::NotFound => Code::Output,
        _ => Code::Input,
    }
}

/// A spline fit: options or a surface that do not suit the fit are bad input; a singular
/// system is a solver failure.
fn spline_code(e: &SplineError) -> Code {
    match e {
        SplineError::Singular { .. } => Code::Internal,
        _ => Code::Input,
    }
}

fn mesh_code(e: &MeshError) -> Code {
    match e {
        MeshError::Spec(_)
        | MeshError::ZRangeOutside { .. }
        | MeshError::Slice(_)
        | MeshError::Boundary(_) => Code::Input,
        _ => Code::Internal,
    }
}

fn fiber_code(e: &FiberError) -> Code {
    use myomesh_worker::trace::TraceError;
    match e {
        FiberError::Mesh(m) => mesh_code(m),
        FiberError::Trace(TraceError::StepTooLarge { .. } | TraceError::InvalidParam { .. }) => {
            Code::Input
        }
        _ => Code::Internal,
    }
}

/// How messages name options: by flag (a command) or by field path (`run`, the service).
#[derive(Debug, Clone)]
pub struct Names {
    /// Long flags of the running command, without the dashes; empty: speak field paths.
    flags: Vec<String>,
    /// The command's own names for fields whose flag is not the field's last segment.
    overrides: &'static [(&'static str, &'static str)],
}

/// Flags named differently from their field's last segment, by command.
fn overrides(command: &str) -> &'static [(&'static str, &'static str)] {
    match command {
        "layers" => &[("mesh.z_range", "muscle-z"), ("mesh.multiple_loops", "loops")],
        "fibers" => &[
            ("fibers.boundary", "bc"),
            ("mesh.multiple_loops", "loops"),
            ("mesh.improve", "no-improve"),
        ],
        _ => &[("mesh.multiple_loops", "loops")],
    }
}

impl Names {
    /// Field paths, as in a job spec.
    pub fn spec() -> Names {
        Names { flags: Vec::new(), overrides: &[] }
    }

    /// The flags of `command` in `cli`.
    pub fn command(cli: &clap::Command, command: &str) -> Names {
        let flags = cli
            .find_subcommand(command)
            .map(|c| c.get_arguments().filter_map(|a| a.get_long()).map(String::from).collect())
            .unwrap_or_default();
        Names { flags, overrides: overrides(command) }
    }

    /// The flag for a field path (`mesh.points_per_ring[0]` → `--points-per-ring`), if the
    /// command has one.
    pub fn flag(&self, field: &str) -> Option<String> {
        let base = field.split('[').next().unwrap_or(field);
        let name = match self.overrides.iter().find(|(f, _)| *f == base) {
            Some((_, flag)) => flag.to_string(),
            None => base.rsplit('.').next().unwrap_or(base).replace('_', "-"),
        };
        self.flags.contains(&name).then(|| format!("--{name}"))
    }

    /// One field error in this naming: `--z-range 200:100: …` or `mesh.z_range = [200, 100]: …`.
    pub fn field_error(&self, e: &FieldError) -> String {
        let allowed = self.text(&e.allowed);
        let Some(flag) = self.flag(&e.field) else {
            return format!("{} = {}: {allowed}", e.field, e.value);
        };
        let part = match e.field.rsplit_once('[') {
            Some((_, "0]")) if is_range(&flag) => " (bottom)",
            Some((_, "1]")) if is_range(&flag) => " (top)",
            Some((_, i)) => match i {
                "0]" => " (x)",
                "1]" => " (y)",
                "2]" => " (z)",
                _ => "",
            },
            None => "",
        };
        let value = match e.value.strip_prefix('[').and_then(|v| v.strip_suffix(']')) {
            Some(v) if is_range(&flag) => v.replace(", ", ":"),
            _ => e.value.clone(),
        };
        format!("{flag}{part} {value}: {allowed}")
    }

    /// `text` with every field path it names replaced by this naming's flag.
    pub fn text(&self, text: &str) -> String {
        if self.flags.is_empty() {
            return text.to_string();
        }
        // Dotted paths only (a bare `surface` is also a word), whole tokens only.
        let mut paths: Vec<String> =
            myomesh_proto::spec::field_paths().into_iter().filter(|p| p.contains('.')).collect();
        paths.sort_by_key(|p| std::cmp::Reverse(p.len()));
        let mut s = text.to_string();
        for p in paths {
            let Some(flag) = self.flag(&p) else { continue };
            s = replace_token(&s, &p, &flag);
        }
        s
    }
}

/// `text` with every whole-token occurrence of `path` replaced (not inside a longer name; an
/// index such as `[0]` may follow).
fn replace_token(text: &str, path: &str, with: &str) -> String {
    let name = |c: char| c.is_alphanumeric() || c == '_' || c == '.' || c == '-';
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(at) = rest.find(path) {
        let before = rest[..at].chars().next_back();
        let after = rest[at + path.len()..].chars().next();
        out.push_str(&rest[..at]);
        let whole = !before.is_some_and(name) && !after.is_some_and(|c| name(c) && c != '.');
        out.push_str(if whole { with } else { path });
        rest = &rest[at + path.len()..];
        // `fibers.step = 0.01` reads `--step 0.01` as a flag.
        if whole && with.starts_with("--") {
            if let Some(r) = rest.strip_prefix(" = ") {
                out.push(' ');
                rest = r;
            }
        }
    }
    out.push_str(rest);
    out
}

fn is_range(flag: &str) -> bool {
    matches!(flag, "--z-range" | "--muscle-z" | "--distal" | "--proximal" | "--heads")
}

/// The whole message of an error: the causes, each printed once (wrappers often quote their
/// source already), spec errors one per line, field paths in `names`.
pub fn render(e: &anyhow::Error, names: &Names) -> String {
    let mut msg = String::new();
    for cause in e.chain() {
        let c = match cause.downcast_ref::<SpecError>() {
            Some(s) => spec_error(s, names),
            None => names.text(&cause.to_string()),
        };
        if msg.contains(&c) {
            continue;
        }
        if let Some(s) = cause.downcast_ref::<SpecError>() {
            // A transparent wrapper printed the spec error in field paths already.
            let raw = s.to_string();
            if let Some(at) = msg.find(&raw) {
                msg.replace_range(at..at + raw.len(), &c);
                continue;
            }
        }
        if !msg.is_empty() {
            msg.push_str(": ");
        }
        msg.push_str(&c);
    }
    msg
}

fn spec_error(s: &SpecError, names: &Names) -> String {
    let head = if names.flags.is_empty() { "invalid job spec:" } else { "invalid options:" };
    let mut out = head.to_string();
    for e in &s.errors {
        out.push_str("\n  ");
        out.push_str(&names.field_error(e));
    }
    out
}

/// Prints panics as internal errors (exit 3 in `main`) instead of Rust's panic text.
pub fn install_panic_hook() {
    std::panic::set_hook(Box::new(|info| {
        let what = info
            .payload()
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| info.payload().downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown cause".to_string());
        let at =
            info.location().map_or(String::new(), |l| format!(" at {}:{}", l.file(), l.line()));
        eprintln!(
            "error: internal error (a bug in myomesh-worker; please report it with the command \
             line): {what}{at}"
        );
    }));
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    fn cli() -> clap::Command {
        crate::Cli::command()
    }

    #[test]
    fn every_option_has_help_text() {
        let mut missing = Vec::new();
        for sub in cli().get_subcommands() {
            for a in sub.get_arguments() {
                if a.get_help().is_none() && a.get_long_help().is_none() {
                    missing.push(format!("{} --{}", sub.get_name(), a.get_id()));
                }
            }
        }
        assert!(missing.is_empty(), "options without --help text: {missing:?}");
    }

    /// Every flag a message of the validator or a library error names, in every command's
    /// naming, exists in that command's parser.
    #[test]
    fn every_flag_named_in_a_message_exists() {
        use myomesh_proto::spec::JobSpec;
        let cli = cli();
        let mut bad = JobSpec::new("");
        bad.mesh.grid = 21;
        bad.mesh.slices = 0;
        bad.mesh.z_range = [2.0, 1.0];
        bad.surface_options.scale = -1.0;
        bad.surface_options.translate = [f64::NAN; 3];
        bad.output.timestamp = Some(-1);
        bad.fibers = Some(myomesh_proto::spec::FiberSpec {
            fibers: 9,
            fine: 2,
            step: -1.0,
            refinement: 0,
            element_length: -1.0,
            ..Default::default()
        });
        bad.spline = Some(myomesh_proto::spec::SplineSpec { rings: 0, ..Default::default() });
        bad.layers = Some(myomesh_proto::spec::LayersSpec {
            fat_thickness: -1.0,
            distal: Some([3.0, 1.0]),
            ..Default::default()
        });
        let err = anyhow::Error::from(bad.validate().unwrap_err());
        let library: Vec<String> = library_messages();
        for sub in cli.get_subcommands() {
            let names = Names::command(&cli, sub.get_name());
            let longs: Vec<&str> = sub.get_arguments().filter_map(|a| a.get_long()).collect();
            let mut texts = vec![render(&err, &names)];
            texts.extend(library.iter().map(|m| names.text(m)));
            for text in texts {
                for flag in flags_in(&text) {
                    assert!(
                        longs.contains(&flag.as_str()),
                        "{}: the message names --{flag}, which it does not have:\n{text}",
                        sub.get_name()
                    );
                }
            }
        }
    }

    /// The messages of library errors that give hints, built from real values.
    fn library_messages() -> Vec<String> {
        use myomesh_worker::fiber_pipeline::FiberError;
        use myomesh_worker::rings::SliceError;
        use myomesh_worker::trace::TraceError;
        vec![
            SliceError::MultipleLoops { index: 3, z: 290.0, areas: vec![10.0, 5.0] }.to_string(),
            TraceError::StepTooLarge { step: 50.0, min_edge: 1.5 }.to_string(),
            FiberError::NothingTraced { traced: 49 }.to_string(),
            FiberError::Unrepaired { invalid: 3, total: 81 }.to_string(),
            myomesh_proto::stl::StlError::Degenerate {
                triangle: 4,
                location: myomesh_proto::stl::Location::Byte(284),
            }
            .to_string(),
        ]
    }

    /// The `--flag` tokens of a text, without the dashes.
    fn flags_in(text: &str) -> Vec<String> {
        let mut out = Vec::new();
        let mut rest = text;
        while let Some(at) = rest.find("--") {
            let tail = &rest[at + 2..];
            let end =
                tail.find(|c: char| !(c.is_ascii_alphanumeric() || c == '-')).unwrap_or(tail.len());
            if end > 0 && tail.as_bytes()[0].is_ascii_alphabetic() {
                out.push(tail[..end].to_string());
            }
            rest = &tail[end..];
        }
        out
    }

    #[test]
    fn field_errors_speak_flags_in_commands_and_paths_in_specs() {
        let cli = cli();
        let e = FieldError {
            field: "mesh.z_range".into(),
            value: "[200, 100]".into(),
            allowed: "the bottom must lie below the top".into(),
        };
        let mesh3d = Names::command(&cli, "mesh3d");
        assert_eq!(mesh3d.field_error(&e), "--z-range 200:100: the bottom must lie below the top");
        let layers = Names::command(&cli, "layers");
        assert!(layers.field_error(&e).starts_with("--muscle-z 200:100"));
        assert_eq!(
            Names::spec().field_error(&e),
            "mesh.z_range = [200, 100]: the bottom must lie below the top"
        );
        // A field the command has no flag for keeps its path; a bare word is not a path.
        let t = mesh3d.text("fibers.fibers and the surface and mesh.grid[0]");
        assert_eq!(t, "fibers.fibers and the surface and --grid[0]");
    }

    #[test]
    fn exit_codes_follow_the_causes() {
        let spec =
            anyhow::Error::from(myomesh_proto::spec::JobSpec::new("").validate().unwrap_err());
        assert_eq!(classify(&spec), Code::Input);
        let io = anyhow::Error::from(std::io::Error::other("disk full"));
        assert_eq!(classify(&io), Code::Output);
        assert_eq!(classify(&partial("2 rows")), Code::Partial);
        assert_eq!(classify(&anyhow::anyhow!("something else")), Code::Internal);
    }
}
