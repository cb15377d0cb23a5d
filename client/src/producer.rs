use std::time::{Duration, Instant};

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample_mut::SampleMut;
use kinehand_proto::{
    monotonic_ns, FrameHeader, GroundTruth, HandHint, Handedness, PoseResult, WireJoints,
    MAX_HEIGHT, MAX_PIXELS, MAX_WIDTH,
};

use crate::error::{transport, CreateError, FrameSizeError, SendError};
use crate::transport::{self as tp, EventService, FramesService, Ipc, ResultsService};

/// A pinhole camera's intrinsics, pixels: focal lengths and principal point (DESIGN.md §1:
/// x right, y down, so both focal lengths are positive).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length x.
    pub fx: f64,
    /// Focal length y.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
}

impl Intrinsics {
    /// NYU's depth camera (Kinect v1 class, 640×480), with y down (DESIGN.md §1).
    pub const NYU: Intrinsics = Intrinsics {
        fx: 588.03,
        fy: 587.07,
        cx: 320.0,
        cy: 240.0,
    };

    /// Intrinsics from focal lengths and principal point.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self { fx, fy, cx, cy }
    }
}

/// Settings of a [`Producer`] ([`Producer::builder`]).
#[derive(Debug, Clone)]
pub struct ProducerBuilder {
    prefix: String,
    stream: u32,
    max_size: (u32, u32),
    intrinsics: Option<Intrinsics>,
    depth_unit_mm: f32,
    linger: Duration,
}

impl ProducerBuilder {
    /// The stream to write (default 0).
    pub fn stream(mut self, stream: u32) -> Self {
        self.stream = stream;
        self
    }

    /// The largest frame, preallocated (default 640×480). Larger frames still go, at the
    /// cost of one allocation ([`Producer`]).
    pub fn max_size(mut self, width: u32, height: u32) -> Self {
        self.max_size = (width, height);
        self
    }

    /// The camera's intrinsics, written into every frame. Without them frames are answered
    /// `bad-frame` (bad intrinsics) unless each loan's header gets its own.
    pub fn intrinsics(mut self, k: Intrinsics) -> Self {
        self.intrinsics = Some(k);
        self
    }

    /// Millimetres per depth unit (default 1.0).
    pub fn depth_unit_mm(mut self, depth_unit_mm: f32) -> Self {
        self.depth_unit_mm = depth_unit_mm;
        self
    }

    /// How long dropping the producer waits, at most, for the answer to its last frame
    /// (default [`Producer::DEFAULT_LINGER`]; see [`Producer::flush`]).
    pub fn linger(mut self, linger: Duration) -> Self {
        self.linger = linger;
        self
    }

    /// Creates the producer: its shared memory, and its subscription to the stream's
    /// results (to see the answers to its frames).
    pub fn create(self) -> Result<Producer, CreateError> {
        let (w, h) = self.max_size;
        let mut p = Producer::create(&self.prefix, self.stream, w, h)?;
        if let Some(k) = self.intrinsics {
            p.set_intrinsics(k);
        }
        p.template.depth_unit_mm = self.depth_unit_mm;
        p.linger = self.linger;
        Ok(p)
    }
}

/// Writes depth frames of one stream into shared memory (camera side).
///
/// Loan a buffer with [`Producer::loan`], fill header and pixels in place, hand it back with
/// [`Producer::send`]: the pixels are written once, by the camera, and read in place by the
/// service. Each send wakes the service through the frames event.
///
/// Frames up to `max_width × max_height` come from memory allocated at creation; a larger
/// frame (up to [`MAX_WIDTH`] × [`MAX_HEIGHT`]) makes iceoryx2 allocate a bigger segment
/// (power-of-two growth), once, at the cost of that one loan.
///
/// # Leaving without losing frames
///
/// A sent frame lives in the producer's shared memory until the service has taken it, and
/// iceoryx2 removes that memory with the publisher. The first send already reaches a service
/// that is subscribed, but the service maps a new producer's memory only when it next looks
/// for publishers (on its next wake), so a producer that sends a burst and exits at once could
/// take its frames with it, unread (iceoryx2 issue #39). The service's
/// answer is the acknowledgement: a producer also subscribes to its stream's results (from
/// creation, so no answer passes unseen), [`Producer::flush`] waits for the answer to the last
/// frame sent, and dropping a producer does that for at most [`Producer::linger`]
/// ([`Producer::DEFAULT_LINGER`]) while a service is attached.
#[derive(Debug)]
pub struct Producer {
    stream: u32,
    next_sequence: u64,
    /// The sequence of the last frame sent whose answer has not been seen yet.
    unanswered: Option<u64>,
    linger: Duration,
    template: FrameHeader,
    publisher: Publisher<Ipc, [u16], FrameHeader>,
    notifier: Notifier<Ipc>,
    /// The stream's results, read only to see the service's answers (see the type docs).
    /// No listener until [`Producer::flush`] has to wait: the service would otherwise wake
    /// this producer (a system call) for every result it publishes.
    answers: Subscriber<Ipc, PoseResult, ()>,
    // Ports must not outlive their services and node; kept here in drop order after them.
    frames: FramesService,
    results: ResultsService,
    results_event: EventService,
    _frames_event: EventService,
    _node: Node<Ipc>,
}

/// A loaned frame buffer in shared memory; fill it and pass it to [`Producer::send`]. Dropping
/// it without sending returns the memory.
#[derive(Debug)]
pub struct FrameLoan {
    sample: SampleMut<Ipc, [u16], FrameHeader>,
}

impl FrameLoan {
    /// The header (pre-filled by [`Producer::loan`]).
    pub fn header(&self) -> &FrameHeader {
        self.sample.user_header()
    }

    /// Where the hand is, when the application knows ([`HandHint::com_uvd`],
    /// [`HandHint::bounding_box`]); without one the service finds the hand itself.
    pub fn set_hint(&mut self, hint: HandHint) -> &mut Self {
        self.sample.user_header_mut().hint = hint;
        self
    }

    /// The true joints (camera mm, DESIGN.md §1 order), for synthetic or labelled frames:
    /// the result then carries its error against them ([`PoseResult::gt_error`]).
    pub fn set_ground_truth(&mut self, joints: &WireJoints) -> &mut Self {
        self.sample.user_header_mut().ground_truth = GroundTruth::new(*joints);
        self
    }

    /// Ground truth of the hand of `side` (with two hands in view the service scores that
    /// hand).
    pub fn set_ground_truth_of(&mut self, joints: &WireJoints, side: Handedness) -> &mut Self {
        self.sample.user_header_mut().ground_truth = GroundTruth::of_hand(*joints, side);
        self
    }

    /// Which hand the frame shows (its only hand, or the hinted one), when the application
    /// knows: the service then neither asks the stream's configuration nor estimates it.
    pub fn set_handedness(&mut self, side: Handedness) -> &mut Self {
        self.sample.user_header_mut().handedness = side;
        self
    }

    /// A value of the application's own, echoed in the result's `user_tag` (e.g. a frame
    /// index of a recording).
    pub fn set_tag(&mut self, tag: u64) -> &mut Self {
        self.sample.user_header_mut().user_tag = tag;
        self
    }

    /// The capture time, `CLOCK_MONOTONIC` ns (left at 0, [`Producer::send`] stamps it).
    /// A camera driver gives the sensor's exposure time here.
    pub fn set_capture_ns(&mut self, capture_ns: u64) -> &mut Self {
        self.sample.user_header_mut().capture_ns = capture_ns;
        self
    }

    /// This frame's intrinsics, when they differ from the producer's (e.g. a camera that
    /// changed its mode).
    pub fn set_intrinsics(&mut self, k: Intrinsics) -> &mut Self {
        self.sample
            .user_header_mut()
            .set_intrinsics(k.fx, k.fy, k.cx, k.cy);
        self
    }

    /// Millimetres per depth unit of this frame, when it differs from the producer's.
    pub fn set_depth_unit_mm(&mut self, depth_unit_mm: f32) -> &mut Self {
        self.sample.user_header_mut().depth_unit_mm = depth_unit_mm;
        self
    }

    /// The raw wire header, writable: for tools that test the service with malformed
    /// frames (an application uses the setters above, which cannot make a header lie).
    #[cfg(feature = "service-side")]
    pub fn raw_header_mut(&mut self) -> &mut FrameHeader {
        self.sample.user_header_mut()
    }

    /// The `width × height` pixels, row-major.
    pub fn pixels(&self) -> &[u16] {
        self.sample.payload()
    }

    /// The pixels, to fill in place.
    pub fn pixels_mut(&mut self) -> &mut [u16] {
        self.sample.payload_mut()
    }
}

fn check_size(width: u32, height: u32) -> Result<(), FrameSizeError> {
    if width == 0 || height == 0 || width > MAX_WIDTH || height > MAX_HEIGHT {
        return Err(FrameSizeError {
            width,
            height,
            max_width: MAX_WIDTH,
            max_height: MAX_HEIGHT,
        });
    }
    Ok(())
}

impl Producer {
    /// How long dropping a producer waits, at most, for the answer to its last frame: far
    /// above a frame's time in the service (the latency budget, 20 ms by default), short
    /// enough not to hold up an application that quits while the service is gone.
    pub const DEFAULT_LINGER: Duration = Duration::from_secs(2);

    /// Settings for a producer under `prefix` ([`kinehand_proto::DEFAULT_PREFIX`] in
    /// production): stream 0, frames up to 640×480 preallocated, no intrinsics, 1 mm per
    /// depth unit, until set otherwise.
    ///
    /// ```no_run
    /// # use kinehand_client::{Intrinsics, Producer};
    /// let producer = Producer::builder("kinehand")
    ///     .stream(0)
    ///     .max_size(640, 480)
    ///     .intrinsics(Intrinsics::new(475.07, 475.07, 315.94, 245.29))
    ///     .create()?;
    /// # Ok::<(), kinehand_client::CreateError>(())
    /// ```
    pub fn builder(prefix: &str) -> ProducerBuilder {
        ProducerBuilder {
            prefix: prefix.to_owned(),
            stream: 0,
            max_size: (640, 480),
            intrinsics: None,
            depth_unit_mm: 1.0,
            linger: Self::DEFAULT_LINGER,
        }
    }

    fn create(
        prefix: &str,
        stream: u32,
        max_width: u32,
        max_height: u32,
    ) -> Result<Self, CreateError> {
        check_size(max_width, max_height)?;
        let node = tp::node("kinehand-producer")?;
        // The results subscriber first: it must exist before the first frame is sent.
        let (results, results_event) = tp::open_results(&node, prefix, stream)?;
        let answers = results
            .subscriber_builder()
            .create()
            .map_err(transport("create results subscriber"))?;
        let (frames, event) = tp::open_frames(&node, prefix, stream)?;
        let publisher = frames
            .publisher_builder()
            .initial_max_slice_len(max_width as usize * max_height as usize)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(tp::qos::FRAMES_PUBLISHER_LOANS)
            .create()
            .map_err(transport("create frames publisher"))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(transport("create frames notifier"))?;
        Ok(Self {
            stream,
            next_sequence: 0,
            unanswered: None,
            linger: Self::DEFAULT_LINGER,
            template: FrameHeader {
                stream,
                ..FrameHeader::default()
            },
            publisher,
            notifier,
            answers,
            frames,
            results,
            results_event,
            _frames_event: event,
            _node: node,
        })
    }

    /// Sets how long dropping the producer waits, at most, for the answer to its last frame
    /// (see [`Producer::flush`]); zero leaves at once.
    pub fn set_linger(&mut self, linger: Duration) {
        self.linger = linger;
    }

    /// How long dropping the producer waits, at most, for the answer to its last frame.
    pub fn linger(&self) -> Duration {
        self.linger
    }

    /// Waits up to `timeout` until the service has answered the last frame sent — and so,
    /// results coming in frame order, every frame before it. `Ok(true)` when it has (or
    /// nothing is outstanding), `Ok(false)` when the time ran out. Afterwards the frames no
    /// longer need this producer's shared memory, so it may be dropped without losing any.
    pub fn flush(&mut self, timeout: Duration) -> Result<bool, SendError> {
        if self.unanswered.is_none() || self.take_answers()? {
            return Ok(true);
        }
        let deadline = Instant::now() + timeout;
        // Created before looking again, so an answer published from here on wakes it.
        let listener = self
            .results_event
            .listener_builder()
            .create()
            .map_err(transport("create results listener"))?;
        loop {
            if self.take_answers()? {
                return Ok(true);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(false);
            }
            // A wake by a signal or for an answer already taken just looks again.
            tp::wait(&listener, left, "wait for answers")?;
        }
    }

    /// Takes the queued answers; `true` once the last frame's is among them.
    fn take_answers(&mut self) -> Result<bool, SendError> {
        while let Some(sample) = self
            .answers
            .receive()
            .map_err(transport("receive answers"))?
        {
            // Older answers (or another producer's on the same stream) are passed over.
            if Some(sample.payload().sequence) == self.unanswered {
                self.unanswered = None;
                return Ok(true);
            }
        }
        Ok(self.unanswered.is_none())
    }

    /// Whether something takes this stream's frames and something publishes its results: a
    /// service that could answer (a frames reader alone, e.g. a recorder, never will).
    fn service_attached(&self) -> bool {
        self.frames.dynamic_config().number_of_subscribers() > 0
            && self.results.dynamic_config().number_of_publishers() > 0
    }

    /// Waits up to `timeout` until a service takes this stream's frames and publishes its
    /// results; `true` when one does (at once if it already runs), `false` when the time ran
    /// out. Frames sent before are not lost either way (safe overflow keeps the newest), but
    /// nobody answers them until a service runs.
    pub fn wait_for_service(&self, timeout: Duration) -> bool {
        crate::transport::wait_until(timeout, || self.service_attached())
    }

    /// Sets the intrinsics written into every following loan's header.
    pub fn set_intrinsics(&mut self, k: Intrinsics) {
        self.template.set_intrinsics(k.fx, k.fy, k.cx, k.cy);
    }

    /// Sets the depth unit (mm per `u16` step) written into every following loan's header.
    pub fn set_depth_unit_mm(&mut self, depth_unit_mm: f32) {
        self.template.depth_unit_mm = depth_unit_mm;
    }

    /// The stream this producer writes.
    pub fn stream(&self) -> u32 {
        self.stream
    }

    /// The sequence number the next loan will carry.
    pub fn next_sequence(&self) -> u64 {
        self.next_sequence
    }

    /// Loans a `width × height` frame buffer. The header is pre-filled: wire version, stream,
    /// size, the intrinsics and depth unit set on the producer, the next sequence number, and
    /// capture time 0 (= stamp at send). The pixels are zeroed (0 = no measurement), so a
    /// partial fill is still a valid frame.
    pub fn loan(&mut self, width: u32, height: u32) -> Result<FrameLoan, SendError> {
        check_size(width, height)?;
        let len = width as usize * height as usize;
        debug_assert!(len <= MAX_PIXELS);
        let mut sample = self
            .publisher
            .loan_slice(len)
            .map_err(transport("loan frame"))?;
        *sample.user_header_mut() = FrameHeader {
            width,
            height,
            sequence: self.next_sequence,
            ..self.template
        };
        Ok(FrameLoan { sample })
    }

    /// Loans a frame and copies `pixels` into it: for replaying recorded frames that already
    /// sit in memory. Prefer [`Producer::loan`] when the camera can write in place.
    pub fn loan_copy(
        &mut self,
        width: u32,
        height: u32,
        pixels: &[u16],
    ) -> Result<FrameLoan, SendError> {
        if pixels.len() as u64 != u64::from(width) * u64::from(height) {
            return Err(SendError::PixelCount {
                got: pixels.len(),
                width,
                height,
            });
        }
        let mut loan = self.loan(width, height)?;
        loan.pixels_mut().copy_from_slice(pixels);
        Ok(loan)
    }

    /// Sends a filled frame and wakes the service. A capture time left at 0 is stamped now;
    /// the following loan continues the sequence after this frame's (so setting a sequence
    /// by hand re-bases the counter). Returns the frame's sequence number.
    ///
    /// Nothing is checked here beyond what the loan and its setters guaranteed: values out
    /// of range (a hint outside the image, intrinsics of zero) are sent as they are and
    /// answered `bad-frame`, with the reason, by the service.
    pub fn send(&mut self, mut loan: FrameLoan) -> Result<u64, SendError> {
        let header = loan.sample.user_header_mut();
        if header.capture_ns == 0 {
            header.capture_ns = monotonic_ns();
        }
        let sequence = header.sequence;
        loan.sample.send().map_err(transport("send frame"))?;
        self.next_sequence = sequence.wrapping_add(1);
        self.unanswered = Some(sequence);
        self.notifier.notify().map_err(transport("notify frames"))?;
        Ok(sequence)
    }
}

impl Drop for Producer {
    /// Waits (at most [`Producer::linger`]) for the answer to the last frame when a service
    /// is attached (frames subscribed, results published), so that frames it has not taken
    /// yet are not removed with this producer's shared memory (see the type docs).
    fn drop(&mut self) {
        if self.unanswered.is_some() && !self.linger.is_zero() && self.service_attached() {
            // Nothing to report an error to; leaving is all that is left to do.
            let _ = self.flush(self.linger);
        }
    }
}
