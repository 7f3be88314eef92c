//! An in-process CAN bus: every frame one endpoint sends reaches every other endpoint and every
//! attached simulated device, as on a real bus (a sender does not receive its own frames).
//!
//! Devices on the bus ([`VirtualNode`], e.g. the simulated ones of [`crate::sim`]) answer
//! synchronously: when a frame is sent, each device's
//! reply is on the bus before `send` returns, so a driver and the devices it talks to can run in
//! lockstep on one thread, deterministically. Time passes only through [`VirtualBus::tick`],
//! when the devices send their periodic frames (heartbeats, IMU output).

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use super::{BusState, CanBus};
use crate::error::BusError;
use crate::frame::CanFrame;

/// How many frames an endpoint holds before it drops the oldest (a real controller's receive
/// FIFO overflows the same way).
pub const ENDPOINT_QUEUE: usize = 4096;

/// Replies to replies are followed this deep at most, so two devices cannot ping-pong forever.
const MAX_RELAY_DEPTH: usize = 8;

/// A device on a [`VirtualBus`]: it sees every frame on the bus and its replies go on the bus
/// before the sender's `send` returns; its periodic frames go out when the bus's time advances
/// ([`VirtualBus::tick`]).
pub trait VirtualNode: Send {
    /// A frame on the bus reached the device; its replies go in `out`.
    fn on_frame(&mut self, frame: &CanFrame, out: &mut Vec<CanFrame>);
    /// Time is now `now` s: the device's periodic frames that are due go in `out`.
    fn tick(&mut self, now: f64, out: &mut Vec<CanFrame>);
}

type Node = Arc<Mutex<dyn VirtualNode>>;

struct Queue {
    frames: VecDeque<CanFrame>,
    dropped: u64,
    open: bool,
}

struct Inner {
    queues: Vec<Queue>,
    nodes: Vec<Node>,
    state: BusState,
    frames: u64,
}

struct Shared {
    inner: Mutex<Inner>,
    arrived: Condvar,
}

/// The bus itself: make endpoints, attach devices, advance time. Cloning gives another handle
/// to the same bus.
#[derive(Clone)]
pub struct VirtualBus {
    shared: Arc<Shared>,
}

/// One node's connection to a [`VirtualBus`]: a [`CanBus`].
pub struct VirtualEndpoint {
    shared: Arc<Shared>,
    index: usize,
}

fn lock(shared: &Shared) -> MutexGuard<'_, Inner> {
    shared.inner.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Default for VirtualBus {
    fn default() -> Self {
        Self::new()
    }
}

impl VirtualBus {
    /// An empty bus in the error-active state.
    #[must_use]
    pub fn new() -> Self {
        Self {
            shared: Arc::new(Shared {
                inner: Mutex::new(Inner {
                    queues: Vec::new(),
                    nodes: Vec::new(),
                    state: BusState::ErrorActive,
                    frames: 0,
                }),
                arrived: Condvar::new(),
            }),
        }
    }

    /// A new endpoint: it receives every frame sent from now on by others.
    #[must_use]
    pub fn endpoint(&self) -> VirtualEndpoint {
        let mut inner = lock(&self.shared);
        inner.queues.push(Queue {
            frames: VecDeque::new(),
            dropped: 0,
            open: true,
        });
        VirtualEndpoint {
            shared: Arc::clone(&self.shared),
            index: inner.queues.len() - 1,
        }
    }

    /// Attaches a simulated device: it sees every frame on the bus and its replies go on the
    /// bus. Keep another `Arc` to the device to move it (e.g. with the plant).
    pub fn attach(&self, node: Arc<Mutex<dyn VirtualNode>>) {
        lock(&self.shared).nodes.push(node);
    }

    /// Advances the devices' clock to `now` (s): each sends what is due (heartbeats, periodic
    /// output), delivered to every endpoint and to the other devices.
    pub fn tick(&self, now: f64) {
        let mut inner = lock(&self.shared);
        let nodes = inner.nodes.clone();
        let mut out = Vec::new();
        for (i, node) in nodes.iter().enumerate() {
            node.lock()
                .unwrap_or_else(PoisonError::into_inner)
                .tick(now, &mut out);
            let frames = std::mem::take(&mut out);
            deliver(&mut inner, &nodes, None, Some(i), frames);
        }
        drop(inner);
        self.shared.arrived.notify_all();
    }

    /// Puts a frame on the bus as if from an outside node: every endpoint and device receives
    /// it (for fault injection: malformed frames, foreign traffic).
    pub fn inject(&self, frame: CanFrame) {
        let mut inner = lock(&self.shared);
        let nodes = inner.nodes.clone();
        deliver(&mut inner, &nodes, None, None, vec![frame]);
        drop(inner);
        self.shared.arrived.notify_all();
    }

    /// Sets the controller state every endpoint reports; while [`BusState::BusOff`], sends fail.
    pub fn set_state(&self, state: BusState) {
        lock(&self.shared).state = state;
    }

    /// Whether `other` is a handle to this same bus.
    #[must_use]
    pub fn same_bus(&self, other: &VirtualBus) -> bool {
        Arc::ptr_eq(&self.shared, &other.shared)
    }

    /// Frames carried since the bus was made.
    #[must_use]
    pub fn frames(&self) -> u64 {
        lock(&self.shared).frames
    }
}

/// Delivers `frames` from endpoint `from_endpoint` or node `from_node` to everyone else, then
/// the devices' replies, breadth first, at most [`MAX_RELAY_DEPTH`] rounds.
fn deliver(
    inner: &mut Inner,
    nodes: &[Node],
    from_endpoint: Option<usize>,
    from_node: Option<usize>,
    frames: Vec<CanFrame>,
) {
    let mut round: Vec<(Option<usize>, Option<usize>, CanFrame)> = frames
        .into_iter()
        .map(|f| (from_endpoint, from_node, f))
        .collect();
    let mut replies = Vec::new();
    for _ in 0..MAX_RELAY_DEPTH {
        if round.is_empty() {
            break;
        }
        let mut next = Vec::new();
        for (endpoint, sender, frame) in round {
            inner.frames += 1;
            for (q, queue) in inner.queues.iter_mut().enumerate() {
                if Some(q) == endpoint || !queue.open {
                    continue;
                }
                if queue.frames.len() >= ENDPOINT_QUEUE {
                    queue.frames.pop_front();
                    queue.dropped += 1;
                }
                queue.frames.push_back(frame);
            }
            for (n, node) in nodes.iter().enumerate() {
                if Some(n) == sender {
                    continue;
                }
                node.lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .on_frame(&frame, &mut replies);
                next.extend(replies.drain(..).map(|f| (None, Some(n), f)));
            }
        }
        round = next;
    }
}

impl VirtualEndpoint {
    /// Frames this endpoint lost because its queue was full.
    #[must_use]
    pub fn dropped(&self) -> u64 {
        lock(&self.shared).queues[self.index].dropped
    }
}

impl Drop for VirtualEndpoint {
    fn drop(&mut self) {
        let mut inner = lock(&self.shared);
        let queue = &mut inner.queues[self.index];
        queue.open = false;
        queue.frames.clear();
    }
}

impl CanBus for VirtualEndpoint {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let mut inner = lock(&self.shared);
        if inner.state == BusState::BusOff {
            return Err(BusError::BusOff);
        }
        let nodes = inner.nodes.clone();
        deliver(&mut inner, &nodes, Some(self.index), None, vec![*frame]);
        drop(inner);
        self.shared.arrived.notify_all();
        Ok(())
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        let deadline = Instant::now() + timeout;
        let mut inner = lock(&self.shared);
        loop {
            if let Some(frame) = inner.queues[self.index].frames.pop_front() {
                return Ok(Some(frame));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            inner = self
                .shared
                .arrived
                .wait_timeout(inner, deadline - now)
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
    }

    fn state(&mut self) -> Result<BusState, BusError> {
        Ok(lock(&self.shared).state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Answers every frame on id 0x10 with the same data on id 0x11, and sends 0x7FF each tick.
    struct Echo;
    impl VirtualNode for Echo {
        fn on_frame(&mut self, frame: &CanFrame, out: &mut Vec<CanFrame>) {
            if frame.id() == 0x10 {
                out.push(CanFrame::new(0x11, frame.data()).unwrap());
            }
        }
        fn tick(&mut self, _now: f64, out: &mut Vec<CanFrame>) {
            out.push(CanFrame::new(0x7FF, &[]).unwrap());
        }
    }

    #[test]
    fn frames_reach_others_not_the_sender() {
        let bus = VirtualBus::new();
        let mut a = bus.endpoint();
        let mut b = bus.endpoint();
        let f = CanFrame::new(0x1, &[1, 2]).unwrap();
        a.send(&f).unwrap();
        assert_eq!(b.try_recv().unwrap(), Some(f));
        assert_eq!(a.try_recv().unwrap(), None);
    }

    #[test]
    fn devices_answer_before_send_returns() {
        let bus = VirtualBus::new();
        bus.attach(Arc::new(Mutex::new(Echo)));
        let mut a = bus.endpoint();
        a.send(&CanFrame::new(0x10, &[9]).unwrap()).unwrap();
        assert_eq!(
            a.try_recv().unwrap(),
            Some(CanFrame::new(0x11, &[9]).unwrap())
        );
        bus.tick(0.1);
        assert_eq!(a.try_recv().unwrap().map(|f| f.id()), Some(0x7FF));
    }

    #[test]
    fn bus_off_refuses_sends_and_timeouts_return() {
        let bus = VirtualBus::new();
        let mut a = bus.endpoint();
        bus.set_state(BusState::BusOff);
        assert!(matches!(
            a.send(&CanFrame::new(1, &[]).unwrap()),
            Err(BusError::BusOff)
        ));
        assert_eq!(a.state().unwrap(), BusState::BusOff);
        assert_eq!(a.recv_timeout(Duration::from_millis(5)).unwrap(), None);
    }

    #[test]
    fn a_receiver_on_another_thread_wakes() {
        let bus = VirtualBus::new();
        let mut a = bus.endpoint();
        let mut b = bus.endpoint();
        let t = std::thread::spawn(move || b.recv_timeout(Duration::from_secs(5)).unwrap());
        std::thread::sleep(Duration::from_millis(20));
        a.send(&CanFrame::new(0x42, &[]).unwrap()).unwrap();
        assert_eq!(t.join().unwrap().map(|f| f.id()), Some(0x42));
    }
}
