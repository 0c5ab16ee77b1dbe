//! The one injected clock. Production is the wall clock (`speedup` 1); simulation runs it
//! `speedup` times faster. Every timer of the simulator and of the station in `--sim` goes
//! through one shared `Clock`, so a 1.5 s failsafe stays 1.5 s of simulated time at any
//! speedup. Built on `tokio::time::Instant`, so tests can pause and advance it.

use protocol::Micros;
use std::time::Duration;
use tokio::time::{Instant, Interval, MissedTickBehavior};

/// A monotonic clock running `speedup` times faster than the tokio clock.
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    /// The tokio instant that is simulated time zero.
    origin: Instant,
    /// Simulated seconds per wall second.
    speedup: f64,
}

impl Clock {
    /// A clock starting now at zero.
    pub fn new(speedup: f64) -> Clock {
        assert!(speedup.is_finite() && speedup > 0.0, "speedup must be positive, got {speedup}");
        Clock { origin: Instant::now(), speedup }
    }

    /// The wall clock (speedup 1).
    pub fn wall() -> Clock {
        Clock::new(1.0)
    }

    /// Simulated seconds per wall second.
    pub fn speedup(&self) -> f64 {
        self.speedup
    }

    /// Time since the clock's origin.
    pub fn now(&self) -> Micros {
        let wall = self.origin.elapsed().as_secs_f64();
        Micros::from_secs_f64(wall * self.speedup)
    }

    /// The wall duration of a span of clock time (never below 1 ms, tokio's timer resolution).
    pub fn wall_duration(&self, clock: Duration) -> Duration {
        clock.div_f64(self.speedup).max(Duration::from_millis(1))
    }

    /// Sleep for a span of clock time.
    pub async fn sleep(&self, clock: Duration) {
        tokio::time::sleep(clock.div_f64(self.speedup)).await
    }

    /// A ticker with a period of clock time. Missed ticks are delayed, not bunched: callers
    /// read [`Clock::now`] and integrate the real elapsed time.
    pub fn interval(&self, clock: Duration) -> Interval {
        let mut i = tokio::time::interval(self.wall_duration(clock));
        i.set_missed_tick_behavior(MissedTickBehavior::Delay);
        i
    }
}
