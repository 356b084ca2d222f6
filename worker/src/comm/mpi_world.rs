//! [`Comm`] over MPI (the `mpi` crate on Open MPI) — the only module that imports `mpi`.
//!
//! [`world`] initialises MPI once per process (singleton init works without `mpirun`) with
//! `Threading::Serialized`: calls may come from any thread, one at a time. The universe is
//! finalised when the last communicator derived from it (the world and every `first(n)`) is
//! dropped. Messages longer than `i32::MAX` bytes are not supported (MPI counts are `int`).

use super::{Comm, ReduceOp};
use mpi::collective::SystemOperation;
use mpi::datatype::PartitionMut;
use mpi::environment::Universe;
use mpi::topology::{Color, Communicator, SimpleCommunicator};
use mpi::traits::*;
use std::sync::Arc;

/// A communicator of MPI ranks.
pub struct MpiComm {
    // Field order matters: the communicator is freed before the universe may finalise.
    comm: SimpleCommunicator,
    universe: Arc<Universe>,
}

impl std::fmt::Debug for MpiComm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "MpiComm(rank {} of {})", self.rank(), self.size())
    }
}

/// The MPI world, or `None` if MPI was already initialised in this process.
pub fn world() -> Option<Box<dyn Comm>> {
    let (universe, _threading) = mpi::initialize_with_threading(mpi::Threading::Serialized)?;
    let comm = universe.world();
    Some(Box::new(MpiComm { comm, universe: Arc::new(universe) }))
}

fn tag(t: u16) -> i32 {
    i32::from(t)
}

/// Tag of the internal synchronisation messages (outside the u16 range of user tags).
const SYNC_TAG: i32 = 1 << 17;

impl MpiComm {
    /// Waits until a message from `from` with tag `t` is there, sleeping between probes
    /// (50 µs doubling to [`MpiComm::max_pause`]) instead of spinning: with more ranks than
    /// cores (8 or 64 ranks on 2 cores) Open MPI's busy-waiting ranks would take the CPU from
    /// the ones working.
    fn wait_for(&self, from: usize, t: i32) {
        let p = self.comm.process_at_rank(from as i32);
        let mut pause = std::time::Duration::from_micros(50);
        let max = self.max_pause();
        while p.immediate_probe_with_tag(t).is_none() {
            std::thread::sleep(pause);
            pause = (pause * 2).min(max);
        }
    }

    /// The longest sleep between two probes: 1 ms, or `MYOMESH_POLL_MAX_US` (for measuring;
    /// 4 ms for 64 ranks on 2 cores looked slower: a rank woken late idles the cores whenever
    /// the ranks it feeds are all waiting).
    fn max_pause(&self) -> std::time::Duration {
        static SET: std::sync::OnceLock<Option<u64>> = std::sync::OnceLock::new();
        let set = *SET
            .get_or_init(|| std::env::var("MYOMESH_POLL_MAX_US").ok().and_then(|v| v.parse().ok()));
        std::time::Duration::from_micros(set.unwrap_or(1000).max(1))
    }

    /// A barrier that sleeps while it waits (see [`MpiComm::wait_for`]): every rank reports
    /// to rank 0, rank 0 releases them. Called before every collective, so the collective
    /// itself finds all ranks ready.
    fn settle(&self) {
        let n = self.size();
        if n == 1 {
            return;
        }
        if self.rank() == 0 {
            for r in 1..n {
                self.wait_for(r, SYNC_TAG);
                let _ = self.comm.process_at_rank(r as i32).receive_vec_with_tag::<u8>(SYNC_TAG);
            }
            for r in 1..n {
                self.comm.process_at_rank(r as i32).send_with_tag(&[1u8][..], SYNC_TAG);
            }
        } else {
            self.comm.process_at_rank(0).send_with_tag(&[1u8][..], SYNC_TAG);
            self.wait_for(0, SYNC_TAG);
            let _ = self.comm.process_at_rank(0).receive_vec_with_tag::<u8>(SYNC_TAG);
        }
    }
}

impl Comm for MpiComm {
    fn rank(&self) -> usize {
        self.comm.rank() as usize
    }
    fn size(&self) -> usize {
        self.comm.size() as usize
    }
    fn barrier(&self) {
        self.settle();
        self.comm.barrier();
    }
    fn broadcast(&self, root: usize, data: &mut Vec<u8>) {
        self.settle();
        let p = self.comm.process_at_rank(root as i32);
        let mut len = data.len() as u64;
        p.broadcast_into(&mut len);
        data.resize(len as usize, 0);
        if len > 0 {
            p.broadcast_into(&mut data[..]);
        }
    }
    fn send(&self, to: usize, t: u16, data: &[u8]) {
        self.comm.process_at_rank(to as i32).send_with_tag(data, tag(t));
    }
    fn recv(&self, from: usize, t: u16) -> Vec<u8> {
        self.wait_for(from, tag(t));
        self.comm.process_at_rank(from as i32).receive_vec_with_tag::<u8>(tag(t)).0
    }
    fn all_reduce(&self, values: &mut [f64], op: ReduceOp) {
        if values.is_empty() {
            return;
        }
        self.settle();
        let send = values.to_vec();
        let op = match op {
            ReduceOp::Sum => SystemOperation::sum(),
            ReduceOp::Min => SystemOperation::min(),
            ReduceOp::Max => SystemOperation::max(),
        };
        self.comm.all_reduce_into(&send[..], values, op);
    }
    fn all_gather(&self, data: &[u8]) -> Vec<Vec<u8>> {
        // One leading byte on every message: an empty Vec's dangling pointer is 0x1, which is
        // Open MPI's MPI_IN_PLACE.
        let mut padded = Vec::with_capacity(data.len() + 1);
        padded.push(0u8);
        padded.extend_from_slice(data);
        self.settle();
        let n = self.size();
        let mut counts = vec![0i32; n];
        self.comm.all_gather_into(&(padded.len() as i32), &mut counts[..]);
        let displs: Vec<i32> = counts
            .iter()
            .scan(0i32, |acc, &c| {
                let d = *acc;
                *acc += c;
                Some(d)
            })
            .collect();
        let total: usize = counts.iter().map(|&c| c as usize).sum();
        let mut buf = vec![0u8; total];
        {
            let mut part = PartitionMut::new(&mut buf[..], &counts[..], &displs[..]);
            self.comm.all_gather_varcount_into(&padded[..], &mut part);
        }
        (0..n)
            .map(|r| buf[displs[r] as usize + 1..(displs[r] + counts[r]) as usize].to_vec())
            .collect()
    }
    fn first(&self, n: usize) -> Option<Box<dyn Comm>> {
        self.settle();
        let color = if self.rank() < n { Color::with_value(0) } else { Color::undefined() };
        let sub = self.comm.split_by_color(color)?;
        Some(Box::new(MpiComm { comm: sub, universe: self.universe.clone() }))
    }
    fn exchange(&self, t: u16, outgoing: &[(usize, Vec<u8>)], from: &[usize]) -> Vec<Vec<u8>> {
        mpi::request::scope(|scope| {
            let requests: Vec<_> = outgoing
                .iter()
                .map(|(to, data)| {
                    self.comm.process_at_rank(*to as i32).immediate_send_with_tag(
                        scope,
                        &data[..],
                        tag(t),
                    )
                })
                .collect();
            let received: Vec<Vec<u8>> = from
                .iter()
                .map(|&r| {
                    self.wait_for(r, tag(t));
                    self.comm.process_at_rank(r as i32).receive_vec_with_tag::<u8>(tag(t)).0
                })
                .collect();
            // Asleep as in `wait_for`: MPI_Wait would spin until the receivers took the data.
            let max = self.max_pause();
            for mut r in requests {
                let mut pause = std::time::Duration::from_micros(20);
                loop {
                    match r.test() {
                        Ok(_) => break,
                        Err(again) => r = again,
                    }
                    std::thread::sleep(pause);
                    pause = (pause * 2).min(max);
                }
            }
            received
        })
    }
}
