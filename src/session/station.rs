//! The operator station: the operator's device, the input guard and the operator site, and the
//! one tick that runs them — in live sessions and in trials alike.
//!
//! One [`Station::tick`] at loop time `t`:
//! 1. read the device (the scripted operator, or a real device on its servo thread), and record
//!    the sample if asked to;
//! 2. pass it through the [`InputGuard`]: while the guard holds (a failed read, an implausible or
//!    stalled sample), nothing new is sent and the arm keeps its last target;
//! 3. step the operator site with the sound sample: predict and send the control, receive,
//!    decode and display;
//! 4. on a newly displayed frame: show the scripted operator the state it carries (a person sees
//!    the picture), and make the Cardboard view of its picture; with the predictive display's
//!    ghost ([`super::ghost`]), the scripted operator is shown the ghost instead, at the frame
//!    rate, as soon as each frame is due: it trusts the ghost — until the video contradicts it
//!    (the person's rule, [`crate::human::trust`]); then it watches the video, as without a
//!    ghost, paying the delay, until the two agree again; with an
//!    [`super::ghost::Overlay`] the ghost is drawn over the frame before the VR stage;
//! 5. render the vibration on the device, clamped to its continuous force; a device that refuses
//!    the command has its force zeroed and the loop goes on.
//!
//! What changed is reported as typed [`Event`]s ([`Station::events`], those of the last tick).
//!
//! Every station — a trial's, a live loop's, the CLI's — is built the same way: the caller says
//! what it wants ([`StationOptions`]), [`StationParts::build`] makes the stages for it, and
//! [`Station::new`] puts them together with the site and the device.

use std::io::Write;

use super::clock::Stopwatch;
use super::operator::OperatorSite;
use super::{Event, SessionError};
use crate::haptics::guard::{GuardConfig, InputGuard};
use crate::haptics::{clamp_force, DeviceState, HapticDevice, TraceWriter};
use crate::human::operator::{OperatorConfig, ScriptedOperator, Shown};
use crate::human::trust::trusts_ghost;
use crate::net::transport::Transport;
use crate::sim::{Model, Scene};
use crate::vr::{VrFrame, VrView};

/// The device the station reads.
pub enum OperatorDevice {
    /// The scripted operator doing the scene's task, shown the displayed frames' states.
    Scripted(Box<ScriptedOperator>),
    /// Any other device: an Omni, a replayed trace (live sessions put it on its servo thread,
    /// [`crate::haptics::servo::Served`]).
    Device(Box<dyn HapticDevice>),
}

impl OperatorDevice {
    /// The scripted operator doing `scene`'s task with `config`.
    pub fn scripted(
        scene: &Scene,
        model: &Model,
        config: &OperatorConfig,
    ) -> Result<Self, SessionError> {
        let op = crate::human::task::scripted_operator(scene, model, config)?;
        Ok(OperatorDevice::Scripted(Box::new(op)))
    }

    fn device(&mut self) -> &mut dyn HapticDevice {
        match self {
            OperatorDevice::Scripted(op) => op.as_mut(),
            OperatorDevice::Device(d) => d.as_mut(),
        }
    }
}

/// A recording of the device's samples (the project's CSV trace).
pub type Recording = TraceWriter<Box<dyn Write + Send>>;

/// What one tick did.
#[derive(Debug, Clone, Default)]
pub struct Tick {
    /// The device's sample as the guard passed it (while it holds, the last sound one); None
    /// before the first sound sample.
    pub hand: Option<DeviceState>,
    /// Whether the guard held: the sample was not sent.
    pub holding: bool,
    /// Whether a new frame was displayed.
    pub shown: bool,
    /// The Cardboard view made of it, with the VR stage on and the frame carrying pixels.
    pub vr: Option<VrFrame>,
}

/// What an operator station has besides its site and its device.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StationOptions {
    /// What the display shows: with the predictive display (the ghost, with or without model
    /// updates) an operator-side twin that the scripted operator watches while it agrees with
    /// the video; with video, drawn over every displayed frame.
    pub display: super::ghost::Display,
    /// The Cardboard view of every displayed frame (Cardboard v1 lens, JPEG quality
    /// [`VR_JPEG_QUALITY`]); with video only (a state-only site has no pictures to show).
    pub vr: bool,
    /// A head-tracked view ([`crate::vr::view`]): the VR stage sends each frame as rendered,
    /// with its stamp, for the page to reproject and correct for the lens itself.
    pub head: bool,
}

/// The JPEG quality of the Cardboard view.
pub const VR_JPEG_QUALITY: u8 = 80;

/// The stages a station is built with ([`StationParts::build`]).
#[derive(Default)]
pub struct StationParts {
    /// The operator-side twin of the predictive display.
    pub ghost: Option<super::ghost::Ghost>,
    /// What draws the ghost over the decoded frames.
    pub overlay: Option<super::ghost::Overlay>,
    /// The VR stage.
    pub vr: Option<VrView>,
}

impl StationParts {
    /// The stages `options` ask for, for a site with (`video`) or without pictures.
    pub fn build(
        scene: &Scene,
        model: &Model,
        options: &StationOptions,
        video: bool,
    ) -> Result<Self, SessionError> {
        let ghost = if options.display.has_ghost() {
            Some(super::ghost::Ghost::new(
                scene,
                model,
                &super::ghost::GhostConfig {
                    learn: options.display == super::ghost::Display::GhostModel,
                    ..Default::default()
                },
            )?)
        } else {
            None
        };
        let overlay = if options.display.has_ghost() && video {
            let (w, h) = (scene.camera.width, scene.camera.height);
            Some(super::ghost::Overlay::new(scene, model, w, h)?)
        } else {
            None
        };
        let vr = if options.vr && video {
            let view = VrView::new(&Default::default(), VR_JPEG_QUALITY)?;
            Some(match options.head {
                true => {
                    let c = &scene.camera;
                    let fixed = crate::vr::view::Fields::new(c.fov_y_deg, 0.0, c.width, c.height);
                    view.head_tracked(c.fields(), fixed)
                }
                false => view,
            })
        } else {
            None
        };
        Ok(StationParts { ghost, overlay, vr })
    }
}

/// The VR stage: on the loop's thread (the trials': the same seed, the same run), or on a thread
/// of its own (the live loops': the loop's 1 kHz tick never waits for it).
enum VrStage {
    Inline(Box<VrView>),
    Thread(VrThread),
}

/// The VR stage on a thread of its own: each displayed frame handed over (one waiting at most: a
/// frame that comes while one waits is not taken, counted), each view it made taken back on a
/// later tick.
struct VrThread {
    jobs: Option<std::sync::mpsc::SyncSender<(crate::media::Image, crate::vr::Stamp)>>,
    done: std::sync::mpsc::Receiver<Result<(VrFrame, f64), crate::vr::VrError>>,
    handle: Option<std::thread::JoinHandle<()>>,
    not_taken: u64,
}

impl VrThread {
    fn spawn(mut view: VrView, stopwatch: Stopwatch) -> Result<Self, SessionError> {
        let (jobs, rx) =
            std::sync::mpsc::sync_channel::<(crate::media::Image, crate::vr::Stamp)>(1);
        let (tx, done) = std::sync::mpsc::channel();
        let handle = std::thread::Builder::new()
            .name("vr-stage".into())
            .spawn(move || {
                for (image, stamp) in rx {
                    let lap = stopwatch.start();
                    let made = view
                        .process_stamped(&image, &stamp)
                        .map(|f| (f, lap.secs() * 1e3));
                    if tx.send(made).is_err() {
                        break;
                    }
                }
            })
            .map_err(SessionError::Thread)?;
        Ok(VrThread {
            jobs: Some(jobs),
            done,
            handle: Some(handle),
            not_taken: 0,
        })
    }

    fn submit(&mut self, image: &crate::media::Image, stamp: crate::vr::Stamp) {
        let Some(jobs) = &self.jobs else { return };
        if jobs.try_send((image.clone(), stamp)).is_err() {
            self.not_taken += 1;
        }
    }
}

impl Drop for VrThread {
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// The operator station (see the module docs).
pub struct Station<T: Transport> {
    site: OperatorSite<T>,
    device: OperatorDevice,
    guard: InputGuard,
    force_limit: f64,
    vr: Option<VrStage>,
    record: Option<Recording>,
    guard_seen: usize,
    buttons: u32,
    vibrating: bool,
    events: Vec<(f64, Event)>,
    vr_ms: Vec<f64>,
    next_ghost_frame: f64,
    trusting_ghost: bool,
    overlay: Option<super::ghost::Overlay>,
    ghosted: Option<crate::media::Image>,
    stopwatch: Stopwatch,
    silent: Option<f64>,
    head: Option<Box<dyn crate::vr::view::HeadSource>>,
}

impl<T: Transport> Station<T> {
    /// A station reading `device` into `site`, with the Omni's input guard and `parts`: the
    /// ghost runs in the site, the overlay draws it over each displayed frame, the VR stage
    /// makes the Cardboard view of each.
    pub fn new(site: OperatorSite<T>, mut device: OperatorDevice, parts: StationParts) -> Self {
        let force_limit = device.device().capabilities().max_continuous_force_n;
        let site = match parts.ghost {
            Some(g) => site.with_ghost(g),
            None => site,
        };
        Station {
            site,
            device,
            guard: InputGuard::new(GuardConfig::default()),
            force_limit,
            vr: parts.vr.map(|v| VrStage::Inline(Box::new(v))),
            record: None,
            guard_seen: 0,
            buttons: 0,
            vibrating: false,
            events: Vec::new(),
            vr_ms: Vec::new(),
            next_ghost_frame: 0.0,
            trusting_ghost: true,
            overlay: parts.overlay,
            ghosted: None,
            stopwatch: Stopwatch::Real,
            silent: None,
            head: None,
        }
    }

    /// Run the VR stage on a thread of its own (the live loops'): each displayed frame is handed
    /// over and the tick goes on; the view comes back in a later tick's [`Tick::vr`]. A frame
    /// displayed while the last is still being made is not taken ([`Station::vr_not_taken`]).
    pub fn vr_on_own_thread(&mut self) -> Result<(), SessionError> {
        if let Some(VrStage::Inline(view)) = self.vr.take() {
            self.vr = Some(VrStage::Thread(VrThread::spawn(*view, self.stopwatch)?));
        }
        Ok(())
    }

    /// Displayed frames the VR stage on its own thread did not take (busy with the last).
    pub fn vr_not_taken(&self) -> u64 {
        match &self.vr {
            Some(VrStage::Thread(t)) => t.not_taken,
            _ => 0,
        }
    }

    /// Read the head from `source` (a head-tracked view): every reading goes to the site's head
    /// predictor, and each control carries the head's turn predicted a round trip ahead.
    pub fn with_head(mut self, source: Box<dyn crate::vr::view::HeadSource>) -> Self {
        self.head = Some(source);
        self
    }

    /// Measure the station's stages (the site's and the VR stage) with `stopwatch`: the loop's
    /// clock's ([`super::clock::Clock::stopwatch`]).
    pub fn set_stopwatch(&mut self, stopwatch: Stopwatch) {
        self.stopwatch = stopwatch;
        self.site.set_stopwatch(stopwatch);
    }

    /// The newest displayed frame with the ghost drawn over it, with an overlay.
    pub fn ghosted(&self) -> Option<&crate::media::Image> {
        self.ghosted.as_ref()
    }

    /// Also record every sample the device gives.
    pub fn record(&mut self, recording: Recording) {
        self.record = Some(recording);
    }

    /// One tick at loop time `t` (see the module docs).
    pub fn tick(&mut self, t: f64) -> Result<Tick, SessionError> {
        self.events.clear();
        let read = self.device.device().read(t);
        if let (Some(w), Ok(s)) = (&mut self.record, &read) {
            w.write(s).map_err(SessionError::Device)?;
        }
        let hand = self.guard.accept(t, read).copied();
        for ev in &self.guard.events()[self.guard_seen..] {
            self.events.push((t, Event::Input(ev.clone())));
        }
        self.guard_seen = self.guard.events().len();
        if let Some(h) = hand.filter(|h| h.buttons != self.buttons) {
            self.buttons = h.buttons;
            self.events.push((t, Event::Buttons(h.buttons)));
        }
        if let Some(turn) = self.head.as_mut().and_then(|h| h.read(t)) {
            self.site.observe_head(t, &turn)?;
        }
        let holding = self.guard.holding();
        let sound = hand.filter(|_| !holding);
        let shown = self.site.step(t, sound.as_ref())?;
        let mut vr = None;
        if let Some(g) = self.site.ghost() {
            let trust = trusts_ghost(
                g.divergence()
                    .last()
                    .map(super::ghost::Divergence::disagreement),
            );
            if trust != self.trusting_ghost {
                self.trusting_ghost = trust;
                self.events.push((t, Event::GhostTrusted(trust)));
            }
            if let OperatorDevice::Scripted(op) = &mut self.device {
                if t + 1e-9 >= self.next_ghost_frame {
                    self.next_ghost_frame += 1.0 / self.site.config().fps;
                    if trust {
                        let o = g.twin().object_pose().translation.vector;
                        op.show(Shown {
                            t,
                            arm_q: g.arm_q(),
                            grasped: g.twin().grasped(),
                            object_m: Some([o.x, o.y, o.z]),
                        });
                    }
                }
            }
        }
        let watching_video = self.site.ghost().is_none() || !self.trusting_ghost;
        if let Some(d) = self.site.latest().filter(|_| shown) {
            if let (OperatorDevice::Scripted(op), Some(s), true) =
                (&mut self.device, d.state, watching_video)
            {
                op.show(Shown {
                    t: d.shown_at,
                    arm_q: s.arm_q,
                    grasped: s.grasped,
                    object_m: Some(s.object_m),
                });
            }
            let camera = d.state.and_then(|s| s.camera);
            if let (Some(o), Some(g), Some(img)) = (&mut self.overlay, self.site.ghost(), &d.image)
            {
                o.set_turn(&camera.map(crate::vr::view::from_wire).unwrap_or_default());
                self.ghosted = Some(o.draw(img, g)?);
            }
            let img = self.ghosted.as_ref().or(d.image.as_ref());
            let stamp = crate::vr::Stamp {
                frame_id: d.frame_id,
                camera,
                head: self.site.head().map(|h| crate::vr::view::to_wire(&h)),
                reference: self
                    .head
                    .as_ref()
                    .and_then(|h| h.reference())
                    .map(|r| crate::vr::view::to_wire(&r)),
            };
            match (&mut self.vr, img) {
                (Some(VrStage::Inline(view)), Some(img)) => {
                    let lap = self.stopwatch.start();
                    vr = Some(view.process_stamped(img, &stamp)?);
                    self.vr_ms.push(lap.secs() * 1e3);
                }
                (Some(VrStage::Thread(t)), Some(img)) => t.submit(img, stamp),
                _ => {}
            }
        }
        if let Some(VrStage::Thread(t)) = &mut self.vr {
            if let Ok(made) = t.done.try_recv() {
                let (view, ms) = made?;
                vr = Some(view);
                self.vr_ms.push(ms);
            }
        }
        let silent = self.site.silent_since();
        if silent != self.silent {
            self.events.push((
                t,
                match silent {
                    Some(since) => Event::RemoteSilent { since },
                    None => Event::RemoteBack,
                },
            ));
            self.silent = silent;
        }
        if self.site.vibrating() != self.vibrating {
            self.vibrating = self.site.vibrating();
            self.events.push((t, Event::Vibration(self.vibrating)));
        }
        let f = clamp_force(self.site.vibration_force(t), self.force_limit);
        let device = self.device.device();
        if let Err(e) = device.command_force(f) {
            device.zero_force();
            self.events.push((t, Event::ForceRefused(e.to_string())));
        }
        Ok(Tick {
            hand,
            holding,
            shown,
            vr,
        })
    }

    /// Stop: zero the device's force and finish the recording.
    pub fn finish(&mut self) -> Result<(), SessionError> {
        self.device.device().zero_force();
        if let Some(w) = self.record.take() {
            w.finish().map_err(SessionError::Device)?;
        }
        Ok(())
    }

    /// The events of the last tick, in order.
    pub fn events(&self) -> &[(f64, Event)] {
        &self.events
    }

    /// The operator site, to change.
    pub fn site_mut(&mut self) -> &mut OperatorSite<T> {
        &mut self.site
    }

    /// The operator site.
    pub fn site(&self) -> &OperatorSite<T> {
        &self.site
    }

    /// The scripted operator, if it is the device.
    pub fn scripted(&self) -> Option<&ScriptedOperator> {
        match &self.device {
            OperatorDevice::Scripted(op) => Some(op),
            OperatorDevice::Device(_) => None,
        }
    }

    /// Samples the input guard refused.
    pub fn refused(&self) -> u64 {
        self.guard.refused()
    }

    /// Time the VR stage took per frame, ms.
    pub fn vr_ms(&self) -> &[f64] {
        &self.vr_ms
    }
}
