//! One bus shared by several drivers (four servos and an IMU on `can0`): each driver gets a
//! [`SharedEndpoint`], itself a [`CanBus`], that receives only the identifiers its filters
//! accept. Whoever receives reads the bus and files every frame into the queues it matches, so
//! no driver misses a frame another one read.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use super::{BusState, CanBus};
use crate::error::BusError;
use crate::frame::CanFrame;

/// Frames an endpoint holds before it drops the oldest.
pub const SHARED_QUEUE: usize = 1024;

/// The longest one read of the underlying bus blocks while others may be waiting, so that a
/// driver with a short timeout is not held up by one with a long one.
const READ_SLICE: Duration = Duration::from_millis(1);

/// Accepts a frame when `id & mask == self.id & mask` (SocketCAN's filter rule), for frames of
/// the given identifier format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IdFilter {
    /// The identifier to match.
    pub id: u32,
    /// Which bits must match.
    pub mask: u32,
    /// Whether it matches 29-bit identifiers (else 11-bit).
    pub extended: bool,
}

impl IdFilter {
    /// Exactly one 11-bit identifier.
    #[must_use]
    pub fn exact(id: u32) -> Self {
        Self {
            id,
            mask: 0x7FF,
            extended: false,
        }
    }

    /// Every 11-bit identifier.
    #[must_use]
    pub fn all() -> Self {
        Self {
            id: 0,
            mask: 0,
            extended: false,
        }
    }

    /// Whether `frame` passes.
    #[must_use]
    pub fn accepts(&self, frame: &CanFrame) -> bool {
        frame.is_extended() == self.extended && frame.id() & self.mask == self.id & self.mask
    }
}

struct Queue {
    filters: Vec<IdFilter>,
    frames: VecDeque<CanFrame>,
    dropped: u64,
}

struct Inner<B> {
    bus: B,
    queues: Vec<Queue>,
}

/// The shared bus. Cloning gives another handle to it.
pub struct SharedBus<B> {
    inner: Arc<Mutex<Inner<B>>>,
}

impl<B> Clone for SharedBus<B> {
    fn clone(&self) -> Self {
        Self {
            inner: Arc::clone(&self.inner),
        }
    }
}

/// One driver's view of a [`SharedBus`].
pub struct SharedEndpoint<B> {
    inner: Arc<Mutex<Inner<B>>>,
    index: usize,
}

fn lock<B>(inner: &Mutex<Inner<B>>) -> MutexGuard<'_, Inner<B>> {
    inner.lock().unwrap_or_else(PoisonError::into_inner)
}

impl<B: CanBus> SharedBus<B> {
    /// Shares `bus`.
    pub fn new(bus: B) -> Self {
        Self {
            inner: Arc::new(Mutex::new(Inner {
                bus,
                queues: Vec::new(),
            })),
        }
    }

    /// An endpoint receiving the frames any of `filters` accepts.
    #[must_use]
    pub fn endpoint(&self, filters: Vec<IdFilter>) -> SharedEndpoint<B> {
        let mut inner = lock(&self.inner);
        inner.queues.push(Queue {
            filters,
            frames: VecDeque::new(),
            dropped: 0,
        });
        SharedEndpoint {
            inner: Arc::clone(&self.inner),
            index: inner.queues.len() - 1,
        }
    }
}

impl<B> SharedEndpoint<B> {
    /// Frames this endpoint lost because its queue was full.
    #[must_use]
    pub fn dropped(&self) -> u64 {
        lock(&self.inner).queues[self.index].dropped
    }
}

fn file<B>(inner: &mut Inner<B>, frame: CanFrame) {
    for queue in &mut inner.queues {
        if queue.filters.iter().any(|f| f.accepts(&frame)) {
            if queue.frames.len() >= SHARED_QUEUE {
                queue.frames.pop_front();
                queue.dropped += 1;
            }
            queue.frames.push_back(frame);
        }
    }
}

impl<B: CanBus> CanBus for SharedEndpoint<B> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let mut inner = lock(&self.inner);
        inner.bus.send(frame)?;
        // Frames a device answers synchronously (the virtual bus) are filed now.
        while let Some(f) = inner.bus.try_recv()? {
            file(&mut inner, f);
        }
        Ok(())
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        let deadline = Instant::now() + timeout;
        loop {
            let mut inner = lock(&self.inner);
            if let Some(frame) = inner.queues[self.index].frames.pop_front() {
                return Ok(Some(frame));
            }
            let now = Instant::now();
            if now >= deadline {
                // One last look at what has already arrived.
                while let Some(f) = inner.bus.try_recv()? {
                    file(&mut inner, f);
                }
                return Ok(inner.queues[self.index].frames.pop_front());
            }
            let wait = (deadline - now).min(READ_SLICE);
            if let Some(f) = inner.bus.recv_timeout(wait)? {
                file(&mut inner, f);
            }
        }
    }

    fn state(&mut self) -> Result<BusState, BusError> {
        lock(&self.inner).bus.state()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::VirtualBus;

    #[test]
    fn each_endpoint_gets_its_ids_whoever_reads() {
        let bus = VirtualBus::new();
        let mut device = bus.endpoint();
        let shared = SharedBus::new(bus.endpoint());
        let mut servo = shared.endpoint(vec![IdFilter::exact(0x01)]);
        let mut imu = shared.endpoint(vec![IdFilter {
            id: 0x020,
            mask: 0x7F0,
            extended: false,
        }]);
        device.send(&CanFrame::new(0x021, &[1]).unwrap()).unwrap();
        device.send(&CanFrame::new(0x001, &[2]).unwrap()).unwrap();
        device.send(&CanFrame::new(0x300, &[3]).unwrap()).unwrap();
        // The servo's read files the IMU's frame too.
        let got = servo.recv_timeout(Duration::from_millis(10)).unwrap();
        assert_eq!(got.map(|f| f.data()[0]), Some(2));
        assert_eq!(imu.try_recv().unwrap().map(|f| f.id()), Some(0x021));
        assert_eq!(imu.try_recv().unwrap(), None);
        assert_eq!(servo.try_recv().unwrap(), None);
    }
}
