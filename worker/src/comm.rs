//! The communicator the parallel algorithm (Alg. 3) runs on: a small trait with a single-rank
//! implementation ([`SingleRank`]) and an MPI one ([`mpi_world`], the only module of the
//! workspace that imports the `mpi` crate). Everything else takes `&dyn Comm`.
//!
//! All messages are bytes; the helpers below encode the few value types the algorithm
//! exchanges (strings, `f64` slices, results). Errors never abort the MPI world: a failing
//! rank reports its error through [`agree`] and every rank returns it, so a pool keeps
//! serving after a failed job.

pub mod mpi_world;

pub use mpi_world::world;

/// Element-wise reduction operator of [`Comm::all_reduce`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReduceOp {
    Sum,
    Min,
    Max,
}

/// A group of ranks that run one job together. Collective calls (`barrier`, `broadcast`,
/// `all_reduce`, `all_gather`, `first`, `exchange`) must be made by every rank of the group in
/// the same order.
pub trait Comm {
    fn rank(&self) -> usize;
    fn size(&self) -> usize;
    fn barrier(&self);
    /// `data` of `root` replaces `data` on every rank (any length).
    fn broadcast(&self, root: usize, data: &mut Vec<u8>);
    /// Point-to-point, blocking; tags let stages keep their messages apart. A rank never
    /// sends to itself.
    fn send(&self, to: usize, tag: u16, data: &[u8]);
    fn recv(&self, from: usize, tag: u16) -> Vec<u8>;
    /// Element-wise reduction of `values` across all ranks, result on all ranks.
    fn all_reduce(&self, values: &mut [f64], op: ReduceOp);
    /// Every rank's bytes, in rank order, on every rank.
    fn all_gather(&self, data: &[u8]) -> Vec<Vec<u8>>;
    /// The first `n` ranks as a new communicator (collective on all ranks; `None` on ranks ≥ n).
    fn first(&self, n: usize) -> Option<Box<dyn Comm>>;
    /// Sends `outgoing[i].1` to rank `outgoing[i].0` and receives one message from each rank
    /// of `from` (in that order), without deadlock whatever the pattern (the neighbour
    /// exchange of ghost layers). Not collective: only the ranks that take part call it.
    fn exchange(&self, tag: u16, outgoing: &[(usize, Vec<u8>)], from: &[usize]) -> Vec<Vec<u8>>;
}

/// Rank 0 of a world of one: broadcasts and reductions are identities, `first(1)` is itself.
/// There is no other rank to send to: `send`/`recv` are never called (they panic).
#[derive(Debug, Clone, Copy, Default)]
pub struct SingleRank;

impl Comm for SingleRank {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn barrier(&self) {}
    fn broadcast(&self, root: usize, _data: &mut Vec<u8>) {
        assert_eq!(root, 0, "broadcast from rank {root} in a world of one");
    }
    fn send(&self, to: usize, _tag: u16, _data: &[u8]) {
        panic!("send to rank {to} in a world of one");
    }
    fn recv(&self, from: usize, _tag: u16) -> Vec<u8> {
        panic!("receive from rank {from} in a world of one");
    }
    fn all_reduce(&self, _values: &mut [f64], _op: ReduceOp) {}
    fn all_gather(&self, data: &[u8]) -> Vec<Vec<u8>> {
        vec![data.to_vec()]
    }
    fn first(&self, n: usize) -> Option<Box<dyn Comm>> {
        (n >= 1).then(|| Box::new(SingleRank) as Box<dyn Comm>)
    }
    fn exchange(&self, _tag: u16, outgoing: &[(usize, Vec<u8>)], from: &[usize]) -> Vec<Vec<u8>> {
        assert!(outgoing.is_empty() && from.is_empty(), "neighbour exchange in a world of one");
        Vec::new()
    }
}

/// `root`'s string on every rank.
pub fn broadcast_string(comm: &dyn Comm, root: usize, s: &str) -> String {
    let mut b = s.as_bytes().to_vec();
    comm.broadcast(root, &mut b);
    String::from_utf8_lossy(&b).into_owned()
}

/// `root`'s bytes on every rank.
pub fn broadcast_bytes(comm: &dyn Comm, root: usize, data: &[u8]) -> Vec<u8> {
    let mut b = data.to_vec();
    comm.broadcast(root, &mut b);
    b
}

/// `root`'s flag on every rank (e.g. "cancelled", polled on rank 0).
pub fn broadcast_flag(comm: &dyn Comm, root: usize, flag: bool) -> bool {
    let mut b = vec![flag as u8];
    comm.broadcast(root, &mut b);
    b.first() == Some(&1)
}

/// Every rank learns every rank's error: `Ok` on all ranks if all were `Ok`, else the list of
/// (rank, message) on all ranks. This is how a failing rank ends a job everywhere without
/// hanging: every rank calls `agree` at the same stage boundaries.
pub fn agree(comm: &dyn Comm, local: Result<(), String>) -> Result<(), Vec<(usize, String)>> {
    let mine = match &local {
        Ok(()) => Vec::new(),
        Err(e) => {
            let mut b = vec![1u8];
            b.extend_from_slice(e.as_bytes());
            b
        }
    };
    let all = comm.all_gather(&mine);
    let errors: Vec<(usize, String)> = all
        .iter()
        .enumerate()
        .filter(|(_, b)| b.first() == Some(&1))
        .map(|(r, b)| (r, String::from_utf8_lossy(&b[1..]).into_owned()))
        .collect();
    if errors.is_empty() { Ok(()) } else { Err(errors) }
}

/// `f64`s as little-endian bytes.
pub fn f64s_to_bytes(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// The inverse of [`f64s_to_bytes`] (a trailing partial value is ignored).
pub fn bytes_to_f64s(bytes: &[u8]) -> Vec<f64> {
    bytes.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("chunk of 8"))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_rank_is_identity() {
        let c = SingleRank;
        assert_eq!((c.rank(), c.size()), (0, 1));
        c.barrier();
        let mut v = vec![1.0, -2.0];
        c.all_reduce(&mut v, ReduceOp::Sum);
        assert_eq!(v, [1.0, -2.0]);
        let mut b = b"abc".to_vec();
        c.broadcast(0, &mut b);
        assert_eq!(b, b"abc");
        assert_eq!(c.all_gather(b"x"), vec![b"x".to_vec()]);
        assert!(c.first(1).is_some());
        assert!(c.first(0).is_none());
        assert_eq!(c.first(1).unwrap().size(), 1);
        assert!(c.exchange(3, &[], &[]).is_empty());
    }

    #[test]
    fn helpers() {
        let c = SingleRank;
        assert_eq!(broadcast_string(&c, 0, "häh"), "häh");
        assert!(broadcast_flag(&c, 0, true));
        assert!(!broadcast_flag(&c, 0, false));
        assert_eq!(agree(&c, Ok(())), Ok(()));
        assert_eq!(agree(&c, Err("bad".into())), Err(vec![(0, "bad".to_string())]));
        let v = [1.5, f64::MAX, -0.0];
        assert_eq!(bytes_to_f64s(&f64s_to_bytes(&v)), v);
    }
}
