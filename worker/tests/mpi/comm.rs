//! The MPI communicator on 4 ranks: every operation of `Comm` and the `agree` helper.

use crate::support::{is_child, require_mpirun, run_child, serial};
use myomesh_worker::comm::{self, Comm, ReduceOp};

#[test]
fn comm_on_four_ranks() {
    let _one_at_a_time = serial();
    if !require_mpirun() {
        return;
    }
    let out = run_child(4, "comm::child_comm");
    assert_eq!(out.matches("comm ok on rank").count(), 4, "{out}");
}

#[test]
fn child_comm() {
    if !is_child("comm::child_comm") {
        return;
    }
    let world = comm::world().expect("MPI initialises once");
    let c: &dyn Comm = world.as_ref();
    let (r, n) = (c.rank(), c.size());
    assert_eq!(n, 4);
    c.barrier();

    // Broadcast of any length, including a length change and zero length.
    let mut b = if r == 2 { vec![7u8; 100_000] } else { vec![1, 2, 3] };
    c.broadcast(2, &mut b);
    assert_eq!(b, vec![7u8; 100_000]);
    let mut e = if r == 0 { Vec::new() } else { vec![9u8; 5] };
    c.broadcast(0, &mut e);
    assert!(e.is_empty());
    assert_eq!(comm::broadcast_string(c, 1, &format!("rank {r}")), "rank 1");
    assert!(comm::broadcast_flag(c, 3, r == 3));

    // Reductions.
    let mut v = [r as f64, -(r as f64), 1.0];
    c.all_reduce(&mut v, ReduceOp::Sum);
    assert_eq!(v, [6.0, -6.0, 4.0]);
    let mut v = [r as f64];
    c.all_reduce(&mut v, ReduceOp::Min);
    assert_eq!(v, [0.0]);
    let mut v = [r as f64];
    c.all_reduce(&mut v, ReduceOp::Max);
    assert_eq!(v, [3.0]);

    // Gather of different lengths (rank 0 sends nothing).
    let all = c.all_gather(&vec![r as u8; r * 3]);
    for (q, d) in all.iter().enumerate() {
        assert_eq!(d, &vec![q as u8; q * 3]);
    }

    // Point-to-point ring, tags kept apart.
    let (next, prev) = ((r + 1) % n, (r + n - 1) % n);
    if r % 2 == 0 {
        c.send(next, 5, &[r as u8; 10]);
        c.send(next, 6, &[100 + r as u8]);
        assert_eq!(c.recv(prev, 5), vec![prev as u8; 10]);
        assert_eq!(c.recv(prev, 6), vec![100 + prev as u8]);
    } else {
        assert_eq!(c.recv(prev, 5), vec![prev as u8; 10]);
        assert_eq!(c.recv(prev, 6), vec![100 + prev as u8]);
        c.send(next, 5, &[r as u8; 10]);
        c.send(next, 6, &[100 + r as u8]);
    }

    // Exchange with everyone at once, large messages (no deadlock whatever the order).
    let others: Vec<usize> = (0..n).filter(|&q| q != r).collect();
    let outgoing: Vec<(usize, Vec<u8>)> =
        others.iter().map(|&q| (q, vec![(r * 10 + q) as u8; 1 << 20])).collect();
    let got = c.exchange(9, &outgoing, &others);
    for (q, d) in others.iter().zip(&got) {
        assert_eq!(d.len(), 1 << 20);
        assert_eq!(d[0], (q * 10 + r) as u8);
    }

    // Sub-communicators.
    let sub = c.first(2);
    assert_eq!(sub.is_some(), r < 2);
    if let Some(s) = &sub {
        assert_eq!((s.rank(), s.size()), (r, 2));
        let mut v = [1.0];
        s.all_reduce(&mut v, ReduceOp::Sum);
        assert_eq!(v, [2.0]);
    }
    drop(sub);
    let all = c.first(8).expect("all ranks are among the first 8");
    assert_eq!(all.size(), 4);

    // Agreement: one failing rank, every rank learns it.
    assert_eq!(comm::agree(c, Ok(())), Ok(()));
    let res = comm::agree(c, if r == 1 { Err("bad subdomain".into()) } else { Ok(()) });
    assert_eq!(res, Err(vec![(1, "bad subdomain".to_string())]));
    println!("comm ok on rank {r}");
}
