//! The one clock of the fabric: `CLOCK_MONOTONIC` nanoseconds, identical in every process
//! of a host. Between hosts (the gateway) each has its own; [`monotonic_minus_realtime_ns`]
//! relates it to the wall clock, which hosts keep in step (NTP, chrony).

/// Nanoseconds of `CLOCK_MONOTONIC`.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid out-pointer; CLOCK_MONOTONIC is always available on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// `CLOCK_MONOTONIC - CLOCK_REALTIME` now, in ns: constant on one host while the wall clock
/// is not stepped. Two hosts whose wall clocks agree differ in it by exactly the difference
/// of their monotonic clocks.
pub fn monotonic_minus_realtime_ns() -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid out-pointer; CLOCK_REALTIME is always available on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_REALTIME, &mut ts) };
    let real = ts.tv_sec as i128 * 1_000_000_000 + ts.tv_nsec as i128;
    (monotonic_ns() as i128 - real) as i64
}

/// Moves the time `t` by `by_ns` (onto another host's clock); 0, an unset time, stays 0 and
/// a set one never becomes 0.
pub fn shift_time(t: &mut u64, by_ns: i64) {
    if *t != 0 {
        *t = (*t as i128 + by_ns as i128).max(1) as u64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_minus_realtime_holds_still_on_one_host() {
        let a = monotonic_minus_realtime_ns();
        std::thread::sleep(std::time::Duration::from_millis(20));
        let b = monotonic_minus_realtime_ns();
        assert!((a - b).abs() < 1_000_000, "{a} then {b}");
        assert!(
            a < 0,
            "monotonic (since boot) is behind the wall clock (since 1970): {a}"
        );
    }
}
