//! The loop's two clocks behind one [`Clock`]: the same stages tick at 1 kHz under either.
//!
//! - [`WallClock`]: real time, for live sessions. It sleeps until each tick is due; when the loop
//!   falls behind by more than 50 ms it skips ahead instead of running a burst of late ticks, and
//!   counts the ticks skipped.
//! - [`VirtualClock`]: tick k is at k ms, at once, for trials: as fast as the machine goes, and the
//!   same seed gives the same run.
//!
//! A stage never reads the wall clock itself: what it measures of its own compute (a render, an
//! encode, a decode, a prediction, the VR stage) it measures with the [`Stopwatch`] its loop's
//! clock hands it ([`Clock::stopwatch`]), and with compute charging on, that is what moves the
//! time its output leaves.

use std::time::{Duration, Instant};

use crate::sim::physics::DT;

/// A source of loop time for 1 kHz ticks.
pub trait Clock {
    /// Wait until the next tick is due and return its loop time, seconds.
    fn tick(&mut self) -> f64;
    /// The loop time now, seconds.
    fn now(&self) -> f64;
    /// Ticks skipped because the loop fell behind (never, on a virtual clock).
    fn skipped(&self) -> u64 {
        0
    }
    /// Whether time is real: stages then charge their compute time to the time their output
    /// leaves (see [`super::RemoteSiteConfig::charge_compute`]).
    fn is_real(&self) -> bool;
    /// How the stages on this clock measure their compute. Compute takes real time on either
    /// clock, so both give [`Stopwatch::Real`].
    fn stopwatch(&self) -> Stopwatch {
        Stopwatch::Real
    }
}

/// How a stage measures its own compute (see the module docs).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub enum Stopwatch {
    /// Monotonic real time.
    #[default]
    Real,
    /// Every span measured is this long: compute charging made exact, for tests.
    Fixed(Duration),
}

impl Stopwatch {
    /// Start measuring.
    pub fn start(self) -> Lap {
        match self {
            Stopwatch::Real => Lap::Real(Instant::now()),
            Stopwatch::Fixed(d) => Lap::Fixed(d),
        }
    }
}

/// A span being measured ([`Stopwatch::start`]).
#[derive(Debug, Clone, Copy)]
pub enum Lap {
    /// Since this instant.
    Real(Instant),
    /// Always this long.
    Fixed(Duration),
}

impl Lap {
    /// How long since the start.
    pub fn elapsed(&self) -> Duration {
        match self {
            Lap::Real(at) => at.elapsed(),
            Lap::Fixed(d) => *d,
        }
    }

    /// How long since the start, seconds.
    pub fn secs(&self) -> f64 {
        self.elapsed().as_secs_f64()
    }
}

/// Real time (see the module docs).
#[derive(Debug)]
pub struct WallClock {
    start: Instant,
    k: u64,
    skipped: u64,
}

impl WallClock {
    /// A clock whose time zero is now.
    pub fn new() -> Self {
        Self::from(Instant::now())
    }

    /// A clock whose time zero is `start`.
    pub fn from(start: Instant) -> Self {
        WallClock {
            start,
            k: 0,
            skipped: 0,
        }
    }
}

impl Default for WallClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for WallClock {
    fn tick(&mut self) -> f64 {
        let target = self.k as f64 * DT;
        let now = self.now();
        if now < target {
            std::thread::sleep(Duration::from_secs_f64(target - now));
        } else if now - target > 0.05 {
            let behind = ((now - target) / DT) as u64;
            self.skipped += behind;
            self.k += behind;
        }
        self.k += 1;
        self.now()
    }

    fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    fn skipped(&self) -> u64 {
        self.skipped
    }

    fn is_real(&self) -> bool {
        true
    }
}

/// Virtual time (see the module docs).
#[derive(Debug, Default, Clone)]
pub struct VirtualClock {
    k: u64,
}

impl VirtualClock {
    /// A clock at tick 0.
    pub fn new() -> Self {
        Self::default()
    }
}

impl Clock for VirtualClock {
    fn tick(&mut self) -> f64 {
        let t = self.now();
        self.k += 1;
        t
    }

    fn now(&self) -> f64 {
        self.k as f64 * DT
    }

    fn is_real(&self) -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn virtual_ticks_are_milliseconds_from_zero() {
        let mut c = VirtualClock::new();
        assert_eq!(c.tick(), 0.0);
        assert_eq!(c.tick(), 1e-3);
        assert_eq!(c.tick(), 2e-3);
        assert_eq!(c.now(), 3e-3);
        assert!(!c.is_real());
    }

    #[test]
    fn a_fixed_stopwatch_measures_its_span_and_a_real_one_real_time() {
        let lap = Stopwatch::Fixed(Duration::from_millis(7)).start();
        std::thread::sleep(Duration::from_millis(2));
        assert_eq!(lap.elapsed(), Duration::from_millis(7));
        let lap = VirtualClock::new().stopwatch().start();
        std::thread::sleep(Duration::from_millis(2));
        assert!(lap.elapsed() >= Duration::from_millis(2));
    }

    #[test]
    fn the_wall_clock_skips_ahead_when_far_behind() {
        let mut c = WallClock::from(Instant::now() - Duration::from_millis(200));
        let t = c.tick();
        assert!(t >= 0.2);
        assert!(c.skipped() >= 150, "{}", c.skipped());
    }
}
