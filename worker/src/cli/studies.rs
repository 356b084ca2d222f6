//! The study commands of the parallel algorithm (`study-levels` = Fig. 1.32, `study-options`
//! = Fig. 1.33, `study-sizes` = Table 1.2): flag parsing, printing and the CSV/SVG files;
//! the work is `myomesh_worker::studies`.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use myomesh_worker::studies::{self, CaseResult, Runner};
use myomesh_worker::toolbox::sizes;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct RunnerArgs {
    /// The muscle surface (STL), long axis along z.
    #[arg(long)]
    surface: PathBuf,
    /// Bottom and top of the fibers, BOTTOM:TOP in surface units.
    #[arg(long, default_value = "72:220", value_parser = super::parse_range, allow_hyphen_values = true)]
    z_range: (f64, f64),
    /// The MPI launcher with its options (split at spaces; `-n RANKS` is appended), or `none`
    /// to run the binary directly (ℓ = 0 only).
    #[arg(long, default_value = "mpirun --oversubscribe")]
    mpirun: String,
    /// Extra arguments for every case's `fibers` command, e.g. "--elements-z 30" (split at spaces).
    #[arg(long, default_value = "", allow_hyphen_values = true)]
    fibers_args: String,
    /// Output directory: the CSV, the SVG and one folder per case.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Subcommand, Debug)]
pub enum StudyCommand {
    /// Fig. 1.32: angle variance of the same 31×31 fibers from (ℓ, m) = (0,3), (1,1), (2,0),
    /// each a real parallel run on 8^ℓ ranks; writes levels.csv and levels.svg. Exits
    /// non-zero if a case failed (its row says why).
    #[command(name = "study-levels")]
    Levels {
        #[command(flatten)]
        run: RunnerArgs,
        /// The (ℓ, m) cases as L:M,L:M,…
        #[arg(long, default_value = "0:3,1:1,2:0", value_parser = parse_pairs, value_delimiter = ',')]
        cases: Vec<(usize, usize)>,
    },
    /// Fig. 1.33: N/D boundary conditions × refinement r × gradient g/s at ℓ, m on 8^ℓ ranks,
    /// ranked by angle variance beside the original's numbers; writes options.csv and options.svg.
    #[command(name = "study-options")]
    Options {
        #[command(flatten)]
        run: RunnerArgs,
        /// Recursion level ℓ of every case (8^ℓ ranks).
        #[arg(long, default_value_t = 1)]
        level: usize,
        /// Fine fibers m between two key fibers in every case.
        #[arg(long, default_value_t = 1)]
        fine: usize,
        /// Refinement factors r.
        #[arg(long, default_value = "1,2,3,4", value_delimiter = ',')]
        refinements: Vec<usize>,
    },
    /// Table 1.2: fibers and file sizes per (ℓ, m) from `sizes`, with the measured sizes of
    /// the real runs in --runs (folders l{ℓ}m{m} written by study-levels); writes sizes.csv
    /// and sizes.svg.
    #[command(name = "study-sizes")]
    Sizes {
        /// The (ℓ, m) rows as L:M,L:M,… (default: the seed's Table 1.2).
        #[arg(long, default_value = "0:0,0:1,1:0,0:3,1:1,2:0,0:7,2:7,2:15", value_parser = parse_pairs, value_delimiter = ',')]
        cases: Vec<(usize, usize)>,
        /// Elements per subdomain in x (the seed's 4).
        #[arg(long, default_value_t = 4)]
        elements: usize,
        /// Points per fiber (1481: z 72…220 at 0.1).
        #[arg(long, default_value_t = 1481)]
        points: usize,
        /// Study directories holding real runs (folders l{ℓ}m{m}).
        #[arg(long, value_delimiter = ',')]
        runs: Vec<PathBuf>,
        /// Output directory for sizes.csv and sizes.svg.
        #[arg(long)]
        out: PathBuf,
    },
}

fn parse_pairs(s: &str) -> Result<(usize, usize), String> {
    let (l, m) = s.split_once(':').ok_or_else(|| format!("{s:?}: want L:M"))?;
    let num = |v: &str| v.trim().parse::<usize>().map_err(|e| format!("{s:?}: {e}"));
    Ok((num(l)?, num(m)?))
}

impl RunnerArgs {
    fn runner(&self) -> Result<Runner> {
        let words = |s: &str| s.split_whitespace().map(String::from).collect::<Vec<_>>();
        let mpirun = if self.mpirun.trim() == "none" { vec![] } else { words(&self.mpirun) };
        Ok(Runner {
            exe: std::env::current_exe().context("cannot locate this binary")?,
            mpirun,
            surface: std::fs::canonicalize(&self.surface)
                .with_context(|| format!("--surface {}", self.surface.display()))?,
            z_range: self.z_range,
            extra: words(&self.fibers_args),
        })
    }
}

pub fn run(quiet: bool, cmd: &StudyCommand) -> Result<()> {
    let say = |l: &str| {
        if !quiet {
            eprintln!("{l}");
        }
    };
    match cmd {
        StudyCommand::Levels { run, cases } => {
            let runner = run.runner()?;
            let results = studies::run_cases(&runner, &studies::level_cases(cases), &run.out, &say);
            let title = "Fig. 1.32: angle variance of 31×31 fibers per (ℓ, m)";
            finish(&run.out, "levels", title, &results)
        }
        StudyCommand::Options { run, level, fine, refinements } => {
            let runner = run.runner()?;
            let cases = studies::option_cases(*level, *fine, refinements);
            let results = studies::run_cases(&runner, &cases, &run.out, &say);
            let title = format!("Fig. 1.33: options at ℓ = {level}, m = {fine} (best at the top)");
            finish(&run.out, "options", &title, &results)
        }
        StudyCommand::Sizes { cases, elements, points, runs, out } => {
            let rows: Vec<_> =
                cases.iter().map(|&(l, m)| sizes::row(l, m, *elements, *points)).collect();
            std::fs::create_dir_all(out).with_context(|| format!("{}", out.display()))?;
            let csv = studies::sizes_with_runs(&rows, runs);
            write(&out.join("sizes.csv"), &csv)?;
            write(&out.join("sizes.svg"), &studies::sizes_svg(&rows, runs))?;
            print!("{}", csv.replace(',', "\t"));
            Ok(())
        }
    }
}

fn finish(out: &Path, stem: &str, title: &str, results: &[CaseResult]) -> Result<()> {
    write(&out.join(format!("{stem}.csv")), &studies::csv(results))?;
    write(&out.join(format!("{stem}.svg")), &studies::svg(title, results))?;
    print!("{}", studies::table(results));
    let failed: Vec<&str> =
        results.iter().filter(|r| r.figures.is_err()).map(|r| r.case.label.as_str()).collect();
    if !failed.is_empty() {
        return Err(super::exit::partial(format!(
            "{} of {} cases failed: {} (their rows say why)",
            failed.len(),
            results.len(),
            failed.join(", ")
        )));
    }
    Ok(())
}

fn write(path: &Path, text: &str) -> Result<()> {
    myomesh_proto::atomic::write_file(path, text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}
