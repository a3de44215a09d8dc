//! The device's servo loop: a thread of its own that runs a [`HapticDevice`] at a fixed rate
//! (1 kHz by default) and exchanges timestamped samples and force commands with the rest of the
//! loop through bounded queues that drop the oldest entry when full (never an unbounded queue,
//! never a lock shared with the servo thread).
//!
//! Each tick it reads the device, publishes the sample, and applies the newest force command
//! (forces not renewed within `command_timeout_s` decay to zero: a stalled consumer never leaves
//! force on). A failed read zeroes the force, is counted and published as a fault, and the loop
//! goes on: the consumer then holds the arm's last target. Live sessions run it on the wall clock;
//! its time stamps are seconds since the loop started.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_queue::ArrayQueue;

use super::{DeviceState, HapticDevice};

/// A force command for the device, with the loop time it was made at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceCommand {
    /// Loop time, seconds.
    pub t: f64,
    /// Force in the device frame, newtons.
    pub force_n: [f64; 3],
}

/// A fault seen by the servo loop.
#[derive(Debug, Clone, PartialEq)]
pub struct Fault {
    /// Loop time, seconds.
    pub t: f64,
    /// What happened.
    pub message: String,
}

struct Shared {
    samples: ArrayQueue<DeviceState>,
    commands: ArrayQueue<ForceCommand>,
    faults: ArrayQueue<Fault>,
    stop: AtomicBool,
    ticks: AtomicU64,
    fault_count: AtomicU64,
}

/// Statistics of a finished (or running) servo loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoStats {
    /// Ticks run.
    pub ticks: u64,
    /// Failed reads.
    pub faults: u64,
}

/// A running servo loop (see the module docs). Dropping it stops the thread and zeroes the force.
pub struct ServoLoop {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
    started: Instant,
}

impl ServoLoop {
    /// Run `device` at `rate_hz` on a new thread. Queues hold `capacity` entries each.
    pub fn spawn(
        mut device: Box<dyn HapticDevice>,
        rate_hz: f64,
        capacity: usize,
        command_timeout_s: f64,
    ) -> std::io::Result<Self> {
        let shared = Arc::new(Shared {
            samples: ArrayQueue::new(capacity.max(1)),
            commands: ArrayQueue::new(capacity.max(1)),
            faults: ArrayQueue::new(capacity.max(1)),
            stop: AtomicBool::new(false),
            ticks: AtomicU64::new(0),
            fault_count: AtomicU64::new(0),
        });
        let started = Instant::now();
        let sh = Arc::clone(&shared);
        let period = Duration::from_secs_f64(1.0 / rate_hz.max(1.0));
        let thread = std::thread::Builder::new()
            .name("haptic-servo".into())
            .spawn(move || {
                let mut next = Instant::now();
                let mut last: Option<ForceCommand> = None;
                while !sh.stop.load(Ordering::Acquire) {
                    let now = started.elapsed().as_secs_f64();
                    match device.read(now) {
                        Ok(s) => {
                            sh.samples.force_push(s);
                        }
                        Err(e) => {
                            device.zero_force();
                            sh.fault_count.fetch_add(1, Ordering::AcqRel);
                            sh.faults.force_push(Fault {
                                t: now,
                                message: e.to_string(),
                            });
                        }
                    }
                    while let Some(c) = sh.commands.pop() {
                        last = Some(c);
                    }
                    let force = match last {
                        Some(c) if now - c.t <= command_timeout_s => c.force_n,
                        _ => [0.0; 3],
                    };
                    if device.command_force(force).is_err() {
                        device.zero_force();
                    }
                    sh.ticks.fetch_add(1, Ordering::AcqRel);
                    next += period;
                    let now_i = Instant::now();
                    if next > now_i {
                        std::thread::sleep(next - now_i);
                    } else {
                        // Running late: do not try to catch up with a burst of ticks.
                        next = now_i;
                    }
                }
                device.zero_force();
            })?;
        Ok(ServoLoop {
            shared,
            thread: Some(thread),
            started,
        })
    }

    /// Seconds since the loop started: the time base of its samples and commands.
    pub fn now(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// Take every sample published since the last call, oldest first.
    pub fn drain_samples(&self) -> Vec<DeviceState> {
        std::iter::from_fn(|| self.shared.samples.pop()).collect()
    }

    /// Take every fault published since the last call.
    pub fn drain_faults(&self) -> Vec<Fault> {
        std::iter::from_fn(|| self.shared.faults.pop()).collect()
    }

    /// Send a force command (newest wins).
    pub fn command(&self, force_n: [f64; 3]) {
        self.shared.commands.force_push(ForceCommand {
            t: self.now(),
            force_n,
        });
    }

    /// Statistics so far.
    pub fn stats(&self) -> ServoStats {
        ServoStats {
            ticks: self.shared.ticks.load(Ordering::Acquire),
            faults: self.shared.fault_count.load(Ordering::Acquire),
        }
    }

    /// Stop the loop and wait for its thread; returns the final statistics.
    pub fn stop(mut self) -> ServoStats {
        self.halt();
        self.stats()
    }

    fn halt(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for ServoLoop {
    fn drop(&mut self) {
        self.halt();
    }
}
