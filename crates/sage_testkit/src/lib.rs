//! # sage_testkit
//!
//! Test helpers (a dev-dependency only):
//!
//! * [`Mutator`]: a seeded mutation fuzzer over committed fixtures — truncation at every byte of
//!   small files (and at every line of larger ones), bit and byte flips, deleted, duplicated and
//!   inserted runs, numbers replaced by huge counts, NaN/Inf and out-of-range values, bracket
//!   runs for deep nesting;
//! * [`fuzz`]: runs a reader on each case under `catch_unwind`, with a watchdog that fails a
//!   case taking longer than a limit (a hang), and reports every panic with its seed;
//! * [`LimitAlloc`]: a global allocator for fuzz test binaries that refuses any single
//!   allocation above a limit, so a size field that would make a reader allocate without bound
//!   fails the case instead of taking the machine's memory.

#![warn(missing_docs)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// A deterministic generator (xorshift64*).
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed (0 is replaced).
    pub fn new(seed: u64) -> Self {
        Self(seed.max(1).wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Replacement tokens for numbers: huge counts, NaN / Inf, out of range, negative, empty.
pub const NASTY_NUMBERS: [&str; 16] = [
    "NaN",
    "nan",
    "inf",
    "-inf",
    "1e30",
    "-1e30",
    "1e309",
    "4294967295",
    "18446744073709551615",
    "99999999999999999999",
    "-1",
    "0",
    "-0",
    "1e-45",
    "0x10",
    "",
];

/// Mutated versions of a fixture.
#[derive(Clone, Debug)]
pub struct Mutator {
    input: Vec<u8>,
    rng: Rng,
}

impl Mutator {
    /// A mutator of `input` with a seed.
    pub fn new(input: &[u8], seed: u64) -> Self {
        Self {
            input: input.to_vec(),
            rng: Rng::new(seed),
        }
    }

    /// The truncations: every prefix of an input up to 4 KiB, else every line boundary and
    /// 256 random cut points.
    pub fn truncations(&mut self) -> Vec<Vec<u8>> {
        let n = self.input.len();
        let cuts: Vec<usize> = if n <= 4096 {
            (0..n).collect()
        } else {
            let mut c: Vec<usize> = (0..n).filter(|&i| self.input[i] == b'\n').collect();
            c.truncate(2048);
            for _ in 0..256 {
                c.push(self.rng.below(n));
            }
            c
        };
        cuts.into_iter().map(|c| self.input[..c].to_vec()).collect()
    }

    /// One random mutation (one to three edits of the fixture).
    pub fn mutate(&mut self) -> Vec<u8> {
        let mut v = self.input.clone();
        for _ in 0..1 + self.rng.below(3) {
            self.edit(&mut v);
        }
        v
    }

    fn edit(&mut self, v: &mut Vec<u8>) {
        let n = v.len();
        if n == 0 {
            v.extend_from_slice(b"0");
            return;
        }
        let at = self.rng.below(n);
        match self.rng.below(9) {
            0 => v[at] ^= 1 << self.rng.below(8),
            1 => {
                const B: &[u8] = b"\0\xff-9.e\n\"[{]}:,= \t#";
                v[at] = B[self.rng.below(B.len())];
            }
            2 => {
                let len = self.rng.below(64.min(n - at) + 1);
                v.drain(at..at + len);
            }
            3 => {
                let len = self.rng.below(64.min(n - at) + 1);
                let run: Vec<u8> = v[at..at + len].to_vec();
                let to = self.rng.below(n);
                v.splice(to..to, run);
            }
            4 => {
                let len = 1 + self.rng.below(16);
                let junk: Vec<u8> = (0..len).map(|_| self.rng.next_u64() as u8).collect();
                v.splice(at..at, junk);
            }
            5 | 6 => {
                // a number (a run of digits, signs, dots and exponents) replaced
                if let Some((s, e)) = number_at(v, at) {
                    let t = NASTY_NUMBERS[self.rng.below(NASTY_NUMBERS.len())];
                    v.splice(s..e, t.bytes());
                } else {
                    v[at] ^= 0x20;
                }
            }
            7 => {
                // deep nesting
                let open = [b'[', b'{', b'('][self.rng.below(3)];
                let depth = 500 + self.rng.below(4_500);
                v.splice(at..at, std::iter::repeat_n(open, depth));
            }
            _ => {
                // a line repeated many times (huge counts of things)
                let s = v[..at]
                    .iter()
                    .rposition(|&b| b == b'\n')
                    .map_or(0, |p| p + 1);
                let e = v[at..]
                    .iter()
                    .position(|&b| b == b'\n')
                    .map_or(n, |p| at + p + 1);
                let line = v[s..e].to_vec();
                let times = 1 + self.rng.below(200);
                for _ in 0..times {
                    v.splice(e..e, line.iter().copied());
                }
            }
        }
    }
}

fn number_at(v: &[u8], at: usize) -> Option<(usize, usize)> {
    let is = |b: u8| b.is_ascii_digit() || matches!(b, b'-' | b'+' | b'.' | b'e' | b'E');
    // the nearest digit at or after `at`
    let d = (at..v.len())
        .chain(0..at)
        .find(|&i| v[i].is_ascii_digit())?;
    let mut s = d;
    while s > 0 && is(v[s - 1]) {
        s -= 1;
    }
    let mut e = d;
    while e < v.len() && is(v[e]) {
        e += 1;
    }
    Some((s, e))
}

/// What a fuzz run found.
#[derive(Clone, Debug, Default)]
pub struct FuzzReport {
    /// Cases run.
    pub cases: usize,
    /// Cases the reader accepted.
    pub accepted: usize,
    /// Cases it refused with an error.
    pub refused: usize,
    /// Panics: (case index, message).
    pub panics: Vec<(usize, String)>,
    /// Error messages that do not name the file (the first few).
    pub unnamed_errors: Vec<String>,
    /// The slowest case, seconds.
    pub slowest: f64,
}

impl FuzzReport {
    /// Prints the report (with the largest allocation so far, from `alloc`) and asserts a clean
    /// run: no panic, every error naming the file, at least `min_cases` cases.
    pub fn check(&self, what: &str, min_cases: usize, alloc: &LimitAlloc) {
        println!(
            "{what}: {} cases, {} accepted, {} refused, {} panics, slowest {:.1} ms, largest allocation {} MB",
            self.cases,
            self.accepted,
            self.refused,
            self.panics.len(),
            self.slowest * 1e3,
            alloc.largest() >> 20
        );
        for (i, m) in self.panics.iter().take(5) {
            println!("  panic in case {i}: {m}");
        }
        for e in &self.unnamed_errors {
            println!("  error without the file name: {e}");
        }
        assert!(
            self.panics.is_empty(),
            "{what}: {} panics",
            self.panics.len()
        );
        assert!(
            self.unnamed_errors.is_empty(),
            "{what}: errors that do not name the file"
        );
        assert!(self.cases >= min_cases, "{what}: only {} cases", self.cases);
    }
}

/// The `FUZZ_CASES` environment variable (random mutations per fixture, for a long run), else
/// `default`.
pub fn per_fixture(default: usize) -> usize {
    std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Runs `read` on every fixture's truncations and on `per_fixture` random mutations of it.
/// `read` returns `Ok` or the error message; every error message must contain `name_in_errors`
/// (the file name given to the reader). A case over `limit` seconds aborts the process with a
/// message (a hang cannot be interrupted in-process).
pub fn fuzz(
    fixtures: &[Vec<u8>],
    per_fixture: usize,
    seed: u64,
    limit: Duration,
    name_in_errors: &str,
    read: impl Fn(&[u8]) -> Result<(), String>,
) -> FuzzReport {
    let t0 = Instant::now();
    let running = std::sync::Arc::new(AtomicBool::new(true));
    let started_ms = std::sync::Arc::new(AtomicUsize::new(0));
    let watchdog = {
        let (running, started_ms) = (running.clone(), started_ms.clone());
        let limit_ms = limit.as_millis() as usize;
        let what = name_in_errors.to_string();
        std::thread::spawn(move || {
            while running.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(50));
                let started = started_ms.load(Ordering::SeqCst);
                let now = t0.elapsed().as_millis() as usize;
                if started > 0 && now > started + limit_ms {
                    eprintln!("fuzz {what}: a case has run for over {limit_ms} ms: a hang");
                    std::process::abort();
                }
            }
        })
    };
    static WHERE: std::sync::Mutex<String> = std::sync::Mutex::new(String::new());
    let prev_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|info| {
        if let (Some(l), Ok(mut w)) = (info.location(), WHERE.lock()) {
            *w = format!("{}:{}", l.file(), l.line());
        }
    }));
    let mut r = FuzzReport::default();
    let mut case = 0usize;
    for (i, f) in fixtures.iter().enumerate() {
        let mut m = Mutator::new(f, seed.wrapping_add(i as u64 * 7919));
        // one case at a time (a long run's cases all at once took 14 GB)
        let truncations = m.truncations();
        let mutations = (0..per_fixture).map(|_| m.mutate());
        for input in truncations.into_iter().chain(mutations) {
            let start = Instant::now();
            started_ms.store(t0.elapsed().as_millis() as usize + 1, Ordering::SeqCst);
            let out = catch_unwind(AssertUnwindSafe(|| read(&input)));
            started_ms.store(0, Ordering::SeqCst);
            r.slowest = r.slowest.max(start.elapsed().as_secs_f64());
            r.cases += 1;
            match out {
                Ok(Ok(())) => r.accepted += 1,
                Ok(Err(e)) => {
                    r.refused += 1;
                    if !e.contains(name_in_errors) && r.unnamed_errors.len() < 5 {
                        r.unnamed_errors.push(e);
                    }
                }
                Err(p) => {
                    let msg = p
                        .downcast_ref::<String>()
                        .cloned()
                        .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                        .unwrap_or_default();
                    let at = WHERE.lock().map(|w| w.clone()).unwrap_or_default();
                    r.panics.push((case, format!("{msg} (at {at})")));
                }
            }
            case += 1;
        }
    }
    std::panic::set_hook(prev_hook);
    running.store(false, Ordering::SeqCst);
    let _ = watchdog.join();
    r
}

/// A global allocator that refuses any single allocation above `limit` bytes (the process
/// then aborts with Rust's "memory allocation failed" message, failing the test run), and
/// remembers the largest request. Install it in a fuzz test binary:
/// `#[global_allocator] static A: LimitAlloc = LimitAlloc::new(1 << 30);`
pub struct LimitAlloc {
    limit: usize,
    largest: AtomicUsize,
}

impl LimitAlloc {
    /// An allocator with a per-allocation limit.
    pub const fn new(limit: usize) -> Self {
        Self {
            limit,
            largest: AtomicUsize::new(0),
        }
    }
    /// The largest single allocation requested so far.
    pub fn largest(&self) -> usize {
        self.largest.load(Ordering::Relaxed)
    }
}

// SAFETY: delegates to the system allocator, refusing (null) only requests above the limit.
unsafe impl GlobalAlloc for LimitAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        self.largest.fetch_max(layout.size(), Ordering::Relaxed);
        if layout.size() > self.limit {
            return std::ptr::null_mut();
        }
        // SAFETY: same layout contract as the caller's
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        self.largest.fetch_max(new_size, Ordering::Relaxed);
        if new_size > self.limit {
            return std::ptr::null_mut();
        }
        // SAFETY: same contract as the caller's
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mutations_are_deterministic_and_different() {
        let f = b"Frames: 12\nFrame Time: 0.0083\n1.0 2.0 3.0\n".to_vec();
        let a: Vec<Vec<u8>> = (0..50)
            .map({
                let mut m = Mutator::new(&f, 3);
                move |_| m.mutate()
            })
            .collect();
        let b: Vec<Vec<u8>> = (0..50)
            .map({
                let mut m = Mutator::new(&f, 3);
                move |_| m.mutate()
            })
            .collect();
        assert_eq!(a, b);
        assert!(a.iter().filter(|x| **x != f).count() > 40);
        assert_eq!(Mutator::new(&f, 1).truncations().len(), f.len());
    }

    #[test]
    fn panics_are_caught_and_reported() {
        let r = fuzz(
            &[b"12345".to_vec()],
            20,
            1,
            Duration::from_secs(5),
            "x",
            |b| {
                if b.len() == 3 {
                    panic!("three");
                }
                Err("x: bad".into())
            },
        );
        // the truncation to "123", and any mutation that happens to make it
        assert!(!r.panics.is_empty());
        assert!(r.panics.iter().all(|(_, m)| m.starts_with("three")));
        assert_eq!(r.cases, 5 + 20);
        assert!(r.unnamed_errors.is_empty());
    }
}
