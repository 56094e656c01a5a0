//! The conformance suite of [`CanBus`]: every implementation must pass the same checks.
//! Each check opens two participants on one bus through a [`Harness`].

#![allow(dead_code)]

use std::time::{Duration, Instant};

use canbus::{CanBus, Event, LinkState};
use canopen::{CanFrame, ErrorFrame, frame::error_class};

/// How a test gets participants of one bus of an implementation.
pub trait Harness {
    /// The bus type.
    type Bus: CanBus;
    /// A new participant.
    fn open(&self) -> Self::Bus;
    /// Takes the interface down or up (`ip link set`, or the virtual bus's marker).
    fn set_link(&self, up: bool);
    /// Puts an error frame on the bus through `bus`.
    fn inject_error(&self, bus: &mut Self::Bus, e: &ErrorFrame);
    /// Frames one unit of [`canbus::BusStats::rx_lost`] stands for when the sender flushed
    /// every `flushed` frames (SocketCAN counts frames, the virtual bus batches).
    fn frames_per_lost(&self, flushed: usize) -> usize;
}

/// The counter a test frame carries in its first four bytes.
fn counter_of(frame: &CanFrame) -> u32 {
    u32::from_le_bytes(frame.data[..4].try_into().unwrap())
}

/// Receives until `pred` matches an event, failing after `timeout` with `what`.
pub fn recv_until(
    bus: &mut impl CanBus,
    timeout: Duration,
    what: &str,
    mut pred: impl FnMut(&Event) -> bool,
) -> Event {
    let deadline = Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        assert!(
            !left.is_zero(),
            "timed out after {timeout:?} waiting for {what}"
        );
        if let Some(e) = bus.recv(left.min(Duration::from_millis(50))).unwrap()
            && pred(&e)
        {
            return e;
        }
    }
}

/// Data frames received within `window`.
pub fn frames_within(bus: &mut impl CanBus, window: Duration) -> Vec<CanFrame> {
    let deadline = Instant::now() + window;
    let mut out = Vec::new();
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return out;
        }
        if let Some(Event::Frame { frame, .. }) = bus.recv(left).unwrap() {
            out.push(frame);
        }
    }
}

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).unwrap()
}

/// Frames reach the other participant unchanged and in order; the sender does not get
/// its own frames back.
pub fn frames_reach_others_not_self<H: Harness>(h: &H) {
    let mut a = h.open();
    let mut b = h.open();
    let sent: Vec<CanFrame> = vec![
        frame(0x080, &[]),
        frame(0x201, &[0x0F, 0, 1, 2, 3, 4]),
        frame(0x7FF, &[0xFF; 8]),
        CanFrame::new_extended(0x1ABC_DEF0, &[1]).unwrap(),
        CanFrame::with_raw_id(0x701 | CanFrame::RTR, &[]).unwrap(),
    ];
    for f in &sent {
        a.send(f).unwrap();
    }
    a.flush().unwrap();
    let mut got = Vec::new();
    while got.len() < sent.len() {
        let e = recv_until(&mut b, Duration::from_secs(5), "the sent frames", |e| {
            matches!(e, Event::Frame { .. })
        });
        if let Event::Frame { frame, stamp_ns } = e {
            assert!(
                stamp_ns > 1_600_000_000_000_000_000,
                "realtime stamp {stamp_ns}"
            );
            got.push(frame);
        }
    }
    assert_eq!(got, sent);
    assert!(
        frames_within(&mut a, Duration::from_millis(100)).is_empty(),
        "own frames must not come back"
    );
    assert_eq!(a.stats().tx_frames, sent.len() as u64);
    assert!(b.stats().rx_frames >= sent.len() as u64);
}

/// `recv` with nothing on the bus returns `None`, no earlier than the timeout.
pub fn recv_times_out<H: Harness>(h: &H) {
    let mut a = h.open();
    let t0 = Instant::now();
    let mut events = Vec::new();
    // Ignore anything else on the bus (another test's leftovers cannot be ruled out on a
    // shared vcan0); what matters is that a quiet wait lasts its timeout.
    while t0.elapsed() < Duration::from_millis(30) {
        if let Some(e) = a.recv(Duration::from_millis(30) - t0.elapsed()).unwrap() {
            events.push(e);
        }
    }
    assert!(t0.elapsed() >= Duration::from_millis(30));
    assert!(t0.elapsed() < Duration::from_secs(5), "watchdog");
    assert!(
        events.iter().all(|e| !matches!(e, Event::Link(_))),
        "no link change expected: {events:?}"
    );
}

/// An error frame (bus off) is delivered as an error event, not a data frame.
pub fn error_frames_are_reported<H: Harness>(h: &H) {
    let mut a = h.open();
    let mut b = h.open();
    let mut e = ErrorFrame::new(error_class::BUS_OFF | error_class::COUNTERS);
    e.data[6] = 255;
    h.inject_error(&mut a, &e);
    a.flush().unwrap();
    let got = recv_until(&mut b, Duration::from_secs(5), "the error frame", |e| {
        matches!(e, Event::Error { .. })
    });
    let Event::Error { error, .. } = got else {
        unreachable!()
    };
    assert!(error.is_bus_off(), "{error}");
    assert_eq!(error.error_counters(), Some((255, 0)));
    assert_eq!(b.stats().rx_error_frames, 1);
}

/// Taking the interface down is reported, sending fails while down, and after it comes
/// back up the bus is reopened and frames flow again.
pub fn link_down_and_up<H: Harness>(h: &H) {
    let mut a = h.open();
    let mut b = h.open();
    h.set_link(false);
    for bus in [&mut a, &mut b] {
        recv_until(bus, Duration::from_secs(5), "link down", |e| {
            *e == Event::Link(LinkState::Down)
        });
        assert_eq!(bus.link(), LinkState::Down);
    }
    assert!(matches!(
        a.send(&frame(0x123, &[1])),
        Err(canbus::BusError::Down(_))
    ));
    h.set_link(true);
    for bus in [&mut a, &mut b] {
        recv_until(bus, Duration::from_secs(5), "link up", |e| {
            *e == Event::Link(LinkState::Up)
        });
        assert_eq!(bus.link(), LinkState::Up);
        assert_eq!(bus.stats().link_downs, 1);
        assert_eq!(bus.stats().reopens, 1);
    }
    a.send(&frame(0x124, &[2])).unwrap();
    a.flush().unwrap();
    let e = recv_until(
        &mut b,
        Duration::from_secs(5),
        "a frame after the link came back",
        |e| matches!(e, Event::Frame { .. }),
    );
    assert!(matches!(e, Event::Frame { frame, .. } if frame == self::frame(0x124, &[2])));
}

/// A burst of 2000 frames arrives complete and in order.
pub fn burst_arrives_complete<H: Harness>(h: &H) {
    let mut a = h.open();
    let mut b = h.open();
    let n = 2000u32;
    let mut got = Vec::new();
    for i in 0..n {
        a.send(&frame(0x181, &i.to_le_bytes())).unwrap();
        if i % 20 == 19 {
            a.flush().unwrap();
            // The receiver keeps up as a driver loop would.
            while let Some(e) = b.recv(Duration::ZERO).unwrap() {
                if let Event::Frame { frame, .. } = e {
                    got.push(counter_of(&frame));
                }
            }
        }
    }
    a.flush().unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while got.len() < n as usize && Instant::now() < deadline {
        if let Some(Event::Frame { frame, .. }) = b.recv(Duration::from_millis(50)).unwrap() {
            got.push(counter_of(&frame));
        }
    }
    assert_eq!(got.len(), n as usize, "frames lost");
    assert!(got.windows(2).all(|w| w[1] == w[0] + 1), "out of order");
    assert_eq!(b.stats().rx_lost, 0);
}

/// A receiver that stops reading while far more frames arrive than its buffer holds loses
/// the overflow and counts it: what it still reads is in order, and read + lost is what
/// was sent.
pub fn an_overrun_is_counted<H: Harness>(h: &H) {
    let mut a = h.open();
    let mut b = h.open();
    const FLUSH: usize = 20;
    // The virtual bus keeps 256 batches; the SocketCAN buffer holds a few thousand frames.
    let n = 12_000u32;
    let mut got = Vec::new();
    for i in 0..n {
        a.send(&frame(0x181, &i.to_le_bytes())).unwrap();
        if (i as usize + 1).is_multiple_of(FLUSH) {
            a.flush().unwrap();
        }
        // The receiver reads the first batch, as a running loop does, then stalls.
        if i as usize + 1 == FLUSH {
            while got.len() < FLUSH {
                let e = recv_until(&mut b, Duration::from_secs(5), "the first batch", |e| {
                    matches!(e, Event::Frame { .. })
                });
                if let Event::Frame { frame, .. } = e {
                    got.push(counter_of(&frame));
                }
            }
            assert_eq!(b.stats().rx_lost, 0);
        }
    }
    a.flush().unwrap();
    assert_eq!(a.stats().tx_dropped, 0, "the sender lost frames");
    let mut quiet = Instant::now();
    let deadline = Instant::now() + Duration::from_secs(20);
    while quiet.elapsed() < Duration::from_millis(300) && Instant::now() < deadline {
        if let Some(Event::Frame { frame, .. }) = b.recv(Duration::from_millis(50)).unwrap() {
            got.push(counter_of(&frame));
            quiet = Instant::now();
        }
    }
    let lost = b.stats().rx_lost as usize;
    assert!(
        lost > 0,
        "no loss counted with {} of {n} frames read",
        got.len()
    );
    assert!(got.windows(2).all(|w| w[1] > w[0]), "out of order");
    assert_eq!(
        got.len() + lost * h.frames_per_lost(FLUSH),
        n as usize,
        "{} frames read, {lost} lost",
        got.len()
    );
}
