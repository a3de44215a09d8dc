//! The remote's video on a thread of its own ([`VideoWorker`]), for the live loops: the 1 kHz
//! physics hands each frame's poses over and goes on stepping while the frame is drawn and
//! encoded, and sends the frame when it is ready. The trials keep the video on the tick
//! ([`super::remote::RemoteSiteConfig::pipelined`] off), where the virtual clock makes a run the
//! same for the same seed.
//!
//! One frame is in flight at most: a frame whose turn comes while the last is still being drawn
//! or encoded is taken when that one is done, late ([`super::RemoteStats::frames_late`]), and
//! a second turn meanwhile is not taken at all ([`super::RemoteStats::frames_not_taken`]), so
//! the video never queues latency up behind a slow frame.

use super::clock::Stopwatch;
use super::SessionError;
use crate::media::codec::{CodecConfig, EncodedFrame, Encoder};
use crate::media::render::{Poses, Renderer};
use crate::media::source::VideoSource;
use crate::media::Image;
use crate::net::wire::{Header, StateFrame};
use crate::sim::{Model, Scene};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TryRecvError};

/// What a frame shows: the scene drawn at poses, or a robot camera's picture.
pub enum Picture {
    /// Draw the model and object at these poses over the background.
    Draw(Poses),
    /// Encode this picture as it is.
    Camera(Image),
}

/// A frame handed to the worker.
pub struct Job {
    /// The state datagram's header (frame number, sim time, state number).
    pub header: Header,
    /// The state the frame shows.
    pub state: StateFrame,
    /// What it shows.
    pub picture: Picture,
    /// Encode it as a keyframe.
    pub keyframe: bool,
    /// What the drawing and encoding are measured with (the loop's clock's).
    pub stopwatch: Stopwatch,
}

/// A frame the worker finished.
pub struct Done {
    /// The state datagram's header.
    pub header: Header,
    /// The state it shows.
    pub state: StateFrame,
    /// The encoded access unit (None: the encoder held it back).
    pub au: Option<EncodedFrame>,
    /// Drawing it took, ms.
    pub render_ms: f64,
    /// Encoding it took, ms.
    pub encode_ms: f64,
}

/// The video on its own thread (see the module docs).
pub struct VideoWorker {
    jobs: Option<SyncSender<Job>>,
    done: Receiver<Result<Done, SessionError>>,
    thread: Option<std::thread::JoinHandle<()>>,
    in_flight: bool,
    adapter: String,
}

impl VideoWorker {
    /// A worker drawing `scene` (its model `model`) over the scene's background and encoding
    /// with `codec`; returns once its renderer and encoder are made (or failed to be).
    pub fn spawn(scene: &Scene, model: &Model, codec: &CodecConfig) -> Result<Self, SessionError> {
        let (jobs_tx, jobs) = sync_channel::<Job>(1);
        let (done_tx, done) = sync_channel::<Result<Done, SessionError>>(2);
        let (ready_tx, ready) = sync_channel::<Result<String, SessionError>>(1);
        let (scene, model, codec) = (scene.clone(), model.clone(), codec.clone());
        let thread = std::thread::Builder::new()
            .name("remote-video".into())
            .spawn(move || {
                let made = (|| -> Result<_, SessionError> {
                    let mut renderer = Renderer::new(&scene, &model, codec.width, codec.height)?;
                    let source = VideoSource::open(&scene.background_source())?;
                    renderer.set_background(source.frame());
                    Ok((renderer, Encoder::new(&codec)?, source))
                })();
                let (mut renderer, mut encoder, mut source) = match made {
                    Ok(parts) => {
                        let _ = ready_tx.send(Ok(parts.0.adapter().to_string()));
                        parts
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                for job in jobs {
                    let r = frame(&mut renderer, &mut encoder, &mut source, job);
                    let failed = r.is_err();
                    if done_tx.send(r).is_err() || failed {
                        return;
                    }
                }
            })
            .map_err(SessionError::Thread)?;
        let adapter = ready
            .recv()
            .map_err(|_| SessionError::Panicked("the remote's video thread"))??;
        Ok(VideoWorker {
            jobs: Some(jobs_tx),
            done,
            thread: Some(thread),
            in_flight: false,
            adapter,
        })
    }

    /// Hand `job` over; false (not taken) while the last frame is still in flight.
    pub fn submit(&mut self, job: Job) -> Result<bool, SessionError> {
        if self.in_flight {
            return Ok(false);
        }
        let jobs = self
            .jobs
            .as_ref()
            .ok_or(SessionError::Panicked("the remote's video thread"))?;
        jobs.send(job)
            .map_err(|_| SessionError::Panicked("the remote's video thread"))?;
        self.in_flight = true;
        Ok(true)
    }

    /// The finished frame, if there is one.
    pub fn poll(&mut self) -> Result<Option<Done>, SessionError> {
        match self.done.try_recv() {
            Ok(r) => {
                self.in_flight = false;
                r.map(Some)
            }
            Err(TryRecvError::Empty) => Ok(None),
            Err(TryRecvError::Disconnected) => {
                Err(SessionError::Panicked("the remote's video thread"))
            }
        }
    }

    /// Whether a frame is in flight (the next is not taken until it is done).
    pub fn busy(&self) -> bool {
        self.in_flight
    }

    /// The renderer's adapter.
    pub fn adapter(&self) -> &str {
        &self.adapter
    }
}

impl Drop for VideoWorker {
    fn drop(&mut self) {
        // Closing the queue ends the thread after the frame in flight.
        self.jobs = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Draw (or take) and encode one frame.
fn frame(
    renderer: &mut Renderer,
    encoder: &mut Encoder,
    source: &mut VideoSource,
    job: Job,
) -> Result<Done, SessionError> {
    let lap = job.stopwatch.start();
    if source.is_live() {
        // A camera that stops giving frames leaves the last one behind the twin.
        if let Ok(img) = source.next_frame() {
            renderer.set_background(img);
        }
    }
    let drawn;
    let image = match &job.picture {
        Picture::Draw(poses) => {
            if let Some(q) = job.state.camera {
                renderer.set_turn(&crate::vr::view::from_wire(q));
            }
            drawn = renderer.render(poses)?;
            &drawn
        }
        Picture::Camera(image) => image,
    };
    let rendered = lap.secs();
    if job.keyframe {
        encoder.request_keyframe();
    }
    let au = encoder.encode(image)?;
    let spent = lap.secs();
    Ok(Done {
        header: job.header,
        state: job.state,
        au,
        render_ms: rendered * 1e3,
        encode_ms: (spent - rendered) * 1e3,
    })
}
