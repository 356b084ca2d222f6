//! The worker's memory allocator settings.
//!
//! glibc's `malloc` maps allocations from 128 KiB on (a threshold that adapts upwards only
//! as mapped chunks are freed) and gives the free memory at the top of its heap back to the
//! system beyond the trim threshold, so a loop that allocates and frees vectors of a few
//! hundred KiB — the distributed solver's halo buffers and multigrid temporaries — page-faults
//! the same memory in again on every pass. Measured on the biceps, ℓ = 2 on 64 ranks oversubscribed on two
//! cores: the level-2 Laplace solve takes 21.4 s instead of 38.0 s with the settings below (50.8 s
//! with the trim threshold and top pad alone), the whole job 46–52 s instead of 62.5 s, with
//! byte-identical fibers.
//!
//! The settings are glibc's environment tunables, read once when a process starts; the crate
//! has no `unsafe` code for `mallopt`, so [`tune`] sets them and re-executes the binary with
//! the same arguments before anything else has run (same process id, so `mpirun`, Slurm and the
//! pool's process groups see the same rank). Processes started from it (the pool's `mpirun`
//! ranks) inherit them. `MYOMESH_MALLOC=default` turns this off; a caller that sets
//! `MALLOC_TRIM_THRESHOLD_` itself keeps its own settings.

/// Trim threshold: free heap memory is kept up to this size (1 GiB), so freed buffers are
/// reused instead of returned and faulted in again.
const TRIM_THRESHOLD: &str = "1073741824";
/// Allocations from this size (32 MiB, glibc's largest) on get their own mapping; smaller
/// ones come from the heap. (The default starts at 128 KiB and adapts, so the halo buffers
/// and V-cycle temporaries of a few hundred KiB were mapped and unmapped on every use.)
const MMAP_THRESHOLD: &str = "33554432";
/// Extra heap grown at each `brk` (16 MiB): fewer system calls while memory grows.
const TOP_PAD: &str = "16777216";

/// Re-executes this binary with the allocator settings if they are not in its environment
/// yet (Linux with glibc only); returns if they are, if they are turned off, or if the
/// re-execution fails (the job then runs with glibc's defaults, only slower).
pub fn tune() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        use std::os::unix::process::CommandExt;
        if std::env::var_os("MALLOC_TRIM_THRESHOLD_").is_some()
            || std::env::var("MYOMESH_MALLOC").is_ok_and(|v| v == "default")
        {
            return;
        }
        let Ok(exe) = std::env::current_exe() else { return };
        let mut args = std::env::args_os();
        let arg0 = args.next().unwrap_or_else(|| exe.clone().into_os_string());
        let err = std::process::Command::new(&exe)
            .arg0(arg0)
            .args(args)
            .env("MALLOC_TRIM_THRESHOLD_", TRIM_THRESHOLD)
            .env("MALLOC_MMAP_THRESHOLD_", MMAP_THRESHOLD)
            .env("MALLOC_TOP_PAD_", TOP_PAD)
            .exec();
        // Only reached if the exec failed: run on with the defaults.
        let _ = err;
    }
}
