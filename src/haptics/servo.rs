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

use super::{Capabilities, DeviceState, HapticDevice, HapticError};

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

/// What [`monitor`] saw.
#[derive(Debug, Clone, PartialEq)]
pub struct Monitored {
    /// Seconds run.
    pub seconds: f64,
    /// The loop's statistics.
    pub stats: ServoStats,
    /// Samples published.
    pub samples: usize,
    /// The newest sample.
    pub last: Option<DeviceState>,
    /// The first ten faults.
    pub faults: Vec<Fault>,
}

/// `teletwin haptics`: run `device` in its servo loop at `rate_hz` for `seconds`, taking its
/// samples and faults every 20 ms as a consumer would.
pub fn monitor(
    device: Box<dyn HapticDevice>,
    rate_hz: f64,
    seconds: f64,
) -> std::io::Result<Monitored> {
    let servo = ServoLoop::spawn(device, rate_hz, 4096, 0.05)?;
    let (mut samples, mut last, mut faults) = (0usize, None, Vec::new());
    while servo.now() < seconds {
        std::thread::sleep(Duration::from_millis(20));
        let s = servo.drain_samples();
        samples += s.len();
        last = s.last().copied().or(last);
        faults.extend(servo.drain_faults());
    }
    faults.truncate(10);
    let seconds = servo.now();
    Ok(Monitored {
        seconds,
        stats: servo.stop(),
        samples,
        last,
        faults,
    })
}

/// A device read through its own servo loop, as a [`HapticDevice`] again: live sessions read the
/// Omni at 1 kHz on the servo thread, whatever else the session's thread is doing (decoding
/// video, the VR stage), and take the newest sample each tick.
///
/// `read` returns the newest sample published since the last read, stamped with the reader's
/// loop time (its `device_t` is the device's own); with none new, the last one again (so the input
/// guard sees the device's clock stand still and judges a stall); a fault newer than every sample
/// is returned as an error. Force commands go to the servo loop (newest wins).
pub struct Served {
    servo: ServoLoop,
    name: String,
    capabilities: Capabilities,
    last: Option<DeviceState>,
}

impl Served {
    /// Run `device` in a servo loop at `rate_hz` (queues of 4096 entries, forces not renewed
    /// within 50 ms decay to zero).
    pub fn spawn(device: Box<dyn HapticDevice>, rate_hz: f64) -> std::io::Result<Self> {
        let name = device.name().to_string();
        let capabilities = device.capabilities();
        Ok(Served {
            servo: ServoLoop::spawn(device, rate_hz, 4096, 0.05)?,
            name,
            capabilities,
            last: None,
        })
    }

    /// The servo loop's statistics so far.
    pub fn stats(&self) -> ServoStats {
        self.servo.stats()
    }
}

impl HapticDevice for Served {
    fn name(&self) -> &str {
        &self.name
    }

    fn capabilities(&self) -> Capabilities {
        self.capabilities
    }

    fn read(&mut self, now: f64) -> Result<DeviceState, HapticError> {
        let newest = self.servo.drain_samples().pop();
        let fault = self.servo.drain_faults().pop();
        if let Some(s) = newest {
            self.last = Some(s);
        }
        match (fault, newest) {
            (Some(f), s) if s.is_none_or(|s| f.t > s.t) => Err(HapticError::Servo(f.message)),
            _ => self
                .last
                .map(|s| DeviceState { t: now, ..s })
                .ok_or_else(|| HapticError::Stalled("no sample from the servo loop yet".into())),
        }
    }

    fn command_force(&mut self, force_n: [f64; 3]) -> Result<(), HapticError> {
        self.servo.command(force_n);
        Ok(())
    }
}

impl Drop for ServoLoop {
    fn drop(&mut self) {
        self.halt();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A device whose joint 0 is the loop time, failing from `fail_from` on.
    struct Clocked {
        fail_from: f64,
    }

    impl HapticDevice for Clocked {
        fn name(&self) -> &str {
            "clocked"
        }
        fn capabilities(&self) -> Capabilities {
            Capabilities {
                max_force_n: 1.0,
                max_continuous_force_n: 0.5,
                workspace_m: [0.0; 6],
                force_output: true,
            }
        }
        fn read(&mut self, now: f64) -> Result<DeviceState, HapticError> {
            if now >= self.fail_from {
                return Err(HapticError::Stalled("test fault".into()));
            }
            Ok(DeviceState {
                t: now,
                device_t: now,
                joints: [now, 0.0, 0.0],
                ..Default::default()
            })
        }
        fn command_force(&mut self, _: [f64; 3]) -> Result<(), HapticError> {
            Ok(())
        }
    }

    /// Polls `f` until it gives a value; panics after two minutes (only a hang takes that long,
    /// however loaded the machine: the test waits for events, not for fixed times).
    fn poll<T>(mut f: impl FnMut() -> Option<T>) -> T {
        let t0 = std::time::Instant::now();
        loop {
            if let Some(v) = f() {
                return v;
            }
            assert!(t0.elapsed().as_secs() < 120, "hung");
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    #[test]
    fn served_reads_give_the_newest_sample_then_the_fault() {
        let mut d = Served::spawn(Box::new(Clocked { fail_from: 1.0 }), 1000.0).unwrap();
        assert_eq!(d.name(), "clocked");
        let a = poll(|| d.read(7.0).ok().filter(|a| a.device_t > 0.05));
        // Stamped with the reader's time; the device's own clock kept.
        assert_eq!(a.t, 7.0);
        assert!(a.joints[0] == a.device_t, "{a:?}");
        // The next read gives a newer sample once the loop has taken one.
        let b = poll(|| {
            d.read(7.05)
                .ok()
                .filter(|b| b.t == 7.05 && b.device_t != a.device_t)
        });
        assert!(b.device_t > a.device_t, "{a:?} then {b:?}");
        // From 1 s of the device's clock on it fails: the fault comes through as an error.
        let e = poll(|| d.read(7.4).err());
        assert!(e.to_string().contains("test fault"), "{e}");
        poll(|| (d.stats().ticks > 100).then_some(()));
    }
}
