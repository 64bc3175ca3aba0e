//! Running a hot loop with the widest vector unit the processor has.
//!
//! The crates are compiled for baseline x86-64 (SSE2, four float32 lanes), so that one binary
//! runs on every machine. [`widest`] runs a closure inside a function compiled for AVX-512 or
//! AVX2, chosen at run time; the closure is inlined there, and the compiler vectorises its loops
//! sixteen or eight lanes wide. The results do not depend on the path: Rust never fuses a
//! multiplication and an addition into an FMA unless asked, and never reorders a floating-point
//! reduction, so each path performs the same IEEE operations on each element in the same order.
//! The tests check that bit for bit on every path the processor can run.

/// The instruction sets [`widest`] chooses between.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Path {
    Plain,
    Avx2,
    Avx512,
}

/// Every path this processor can run, narrowest first.
pub fn available() -> Vec<Path> {
    let mut paths = vec![Path::Plain];
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            paths.push(Path::Avx2);
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            paths.push(Path::Avx512);
        }
    }
    paths
}

thread_local! {
    /// A path forced on this thread in place of the widest ([`on_each_path`], for tests).
    static FORCED: std::cell::Cell<Option<Path>> = const { std::cell::Cell::new(None) };
}

/// Runs `f` with each available path forced on this thread; returns `(path, result)`. For tests
/// that compare the paths.
pub fn on_each_path<R>(f: impl Fn() -> R) -> Vec<(Path, R)> {
    available()
        .into_iter()
        .map(|path| {
            FORCED.set(Some(path));
            let out = f();
            FORCED.set(None);
            (path, out)
        })
        .collect()
}

#[inline(always)]
fn chosen() -> Path {
    if let Some(path) = FORCED.get() {
        return path;
    }
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return Path::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            return Path::Avx2;
        }
    }
    Path::Plain
}

/// Runs `f`, compiled for AVX-512 or AVX2 where the processor has them.
#[inline(always)]
pub fn widest<R>(f: impl FnOnce() -> R) -> R {
    match chosen() {
        // SAFETY: `chosen` picks a path only where the processor has its feature.
        #[cfg(target_arch = "x86_64")]
        Path::Avx512 => unsafe { with_avx512(f) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Path::Avx2 => unsafe { with_avx2(f) },
        _ => f(),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn with_avx512<R>(f: impl FnOnce() -> R) -> R {
    f()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn with_avx2<R>(f: impl FnOnce() -> R) -> R {
    f()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forcing_a_path_runs_on_it_and_plain_is_always_there() {
        let paths = available();
        assert_eq!(paths[0], Path::Plain);
        let seen: Vec<Path> = on_each_path(chosen).into_iter().map(|(_, p)| p).collect();
        assert_eq!(seen, paths);
        assert_eq!(FORCED.get(), None, "the override is cleared");
    }
}
