//! A small seeded mutator (xorshift64*), after the byte-level strategies of AFL/libFuzzer:
//! bit flips, interesting values, chunk insertion, deletion and duplication, truncation.

use std::time::{Duration, Instant};

/// A deterministic random source.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 { 0 } else { (self.next() % n as u64) as usize }
    }
}

const INTERESTING: [&[u8]; 10] = [
    &[0],
    &[0xff],
    &[0x7f],
    &[0x80],
    &[0xff, 0xff, 0xff, 0xff],
    &[0x00, 0x00, 0xc0, 0x7f], // f32 NaN
    &[0x00, 0x00, 0x80, 0x7f], // f32 +inf
    &[0xff, 0xff, 0x7f, 0x7f], // f32 max
    &[0x01, 0x00, 0x00, 0x00],
    &[0x00, 0x00, 0x00, 0x80], // -0.0 / i32 min
];

/// One to four mutations of `input`.
pub fn mutate(input: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut v = input.to_vec();
    for _ in 0..1 + rng.below(4) {
        let n = v.len();
        match rng.below(8) {
            0 if n > 0 => {
                let i = rng.below(n);
                v[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = rng.below(n);
                v[i] = rng.next() as u8;
            }
            2 => {
                let val = INTERESTING[rng.below(INTERESTING.len())];
                let i = rng.below(n + 1);
                for (k, b) in val.iter().enumerate() {
                    if i + k < v.len() {
                        v[i + k] = *b;
                    }
                }
            }
            3 if n > 0 => {
                let i = rng.below(n);
                let len = 1 + rng.below((n - i).min(64));
                v.drain(i..i + len);
            }
            4 if n > 0 => {
                let i = rng.below(n);
                let len = 1 + rng.below((n - i).min(64));
                let chunk: Vec<u8> = v[i..i + len].to_vec();
                let at = rng.below(v.len() + 1);
                v.splice(at..at, chunk);
            }
            5 if n > 0 => v.truncate(rng.below(n)),
            6 => {
                let at = rng.below(n + 1);
                let len = 1 + rng.below(16);
                let junk: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
                v.splice(at..at, junk);
            }
            _ => {}
        }
    }
    v
}

/// A mutation of a seed input of the fuzzer's own kind (e.g. a spec field set out of range).
pub type Mutator = dyn Fn(&[u8], &mut Rng) -> Vec<u8>;

/// An input that panicked, with the panic's message.
pub type Failure = (Vec<u8>, String);

/// Runs `case` on `cases` mutations of the seeds (half of them by `extra`, if given) (or until `cap` passes), catching panics;
/// returns the first input that panicked, with its message.
pub fn fuzz(
    seeds: &[Vec<u8>],
    cases: usize,
    cap: Duration,
    seed: u64,
    extra: Option<&Mutator>,
    case: &dyn Fn(&[u8]),
) -> (usize, Option<Failure>) {
    let scale = std::env::var("MYOMESH_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .map_or(1.0, |s| (s / cap.as_secs_f64()).max(1.0));
    let (cases, cap) = ((cases as f64 * scale) as usize, cap.mul_f64(scale));
    let mut rng = Rng::new(seed);
    let start = Instant::now();
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let mut done = 0;
    let mut found = None;
    for _ in 0..cases {
        if start.elapsed() > cap {
            break;
        }
        let base = &seeds[rng.below(seeds.len())];
        let input = match extra {
            Some(f) if rng.below(2) == 0 => f(base, &mut rng),
            _ => mutate(base, &mut rng),
        };
        done += 1;
        if let Err(p) = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| case(&input))) {
            let msg = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            found = Some((input, msg));
            break;
        }
    }
    std::panic::set_hook(hook);
    (done, found)
}
