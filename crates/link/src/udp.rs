//! A thin non-blocking UDP transport over [`Link`]: one socket, a list of destinations, every
//! datagram through the codec.

use crate::codec::{DropReason, EncodedFrame, Link, Received};
use crate::dialect::MavMessage;
use crate::signing::SigningTime;
use std::io;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};

/// Receive buffer: larger than any datagram of packed MAVLink frames a sender makes (a bigger
/// datagram is cut by the socket and its last frame counted as truncated).
const DATAGRAM_CAPACITY: usize = 4096;

/// A UDP endpoint of a link.
#[derive(Debug)]
pub struct UdpLink {
    socket: UdpSocket,
    link: Link,
    destinations: Vec<SocketAddr>,
    buf: Box<[u8; DATAGRAM_CAPACITY]>,
}

impl UdpLink {
    /// Bind a non-blocking socket at `addr` for `link`.
    pub fn bind(addr: impl ToSocketAddrs, link: Link) -> io::Result<Self> {
        let socket = UdpSocket::bind(addr)?;
        socket.set_nonblocking(true)?;
        Ok(Self {
            socket,
            link,
            destinations: Vec::new(),
            buf: Box::new([0; DATAGRAM_CAPACITY]),
        })
    }

    /// Allow sending to broadcast addresses (SO_BROADCAST).
    pub fn set_broadcast(&self, on: bool) -> io::Result<()> {
        self.socket.set_broadcast(on)
    }

    /// The local address (to learn the port after binding port 0).
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Where [`UdpLink::send`] sends (peers, a broadcast address, the ground station).
    pub fn set_destinations(&mut self, destinations: Vec<SocketAddr>) {
        self.destinations = destinations;
    }

    /// The destinations.
    pub fn destinations(&self) -> &[SocketAddr] {
        &self.destinations
    }

    /// The codec (its counters and configuration).
    pub fn link(&self) -> &Link {
        &self.link
    }

    /// Sign `msg` once and send it to every destination. Returns the destinations reached; a
    /// full socket buffer (`WouldBlock`) skips that destination rather than blocking, and a
    /// destination that fails (unreachable, refused) does not keep the frame from the others:
    /// the first error is returned only when no destination was reached.
    pub fn send(&mut self, msg: &MavMessage) -> io::Result<usize> {
        let frame = self.link.encode(msg);
        let mut sent = 0;
        let mut first_error = None;
        for i in 0..self.destinations.len() {
            match self.socket.send_to(frame.as_bytes(), self.destinations[i]) {
                Ok(_) => sent += 1,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                Err(e) => {
                    first_error.get_or_insert(e);
                }
            }
        }
        match first_error {
            Some(e) if sent == 0 => Err(e),
            _ => Ok(sent),
        }
    }

    /// Sign `msg` and send it to `to` only.
    pub fn send_to(&mut self, msg: &MavMessage, to: SocketAddr) -> io::Result<()> {
        let frame = self.link.encode(msg);
        self.send_frame(&frame, to)
    }

    /// Send an already encoded frame (e.g. one frame to several sockets).
    pub fn send_frame(&self, frame: &EncodedFrame, to: SocketAddr) -> io::Result<()> {
        self.socket.send_to(frame.as_bytes(), to).map(|_| ())
    }

    /// Read up to `max_datagrams` pending datagrams without blocking, decoding each against the
    /// system clock; `on_frame` gets every frame that passed the checks and its source. Dropped
    /// frames only count in [`Link::counters`]. Returns the datagrams read.
    pub fn poll(
        &mut self,
        max_datagrams: usize,
        mut on_frame: impl FnMut(Received, SocketAddr),
    ) -> io::Result<usize> {
        self.poll_all(max_datagrams, |r, from| {
            if let Ok(r) = r {
                on_frame(r, from);
            }
        })
    }

    /// [`UdpLink::poll`], with the dropped frames' reasons too.
    pub fn poll_all(
        &mut self,
        max_datagrams: usize,
        mut each: impl FnMut(Result<Received, DropReason>, SocketAddr),
    ) -> io::Result<usize> {
        let mut read = 0;
        while read < max_datagrams {
            let (n, from) = match self.socket.recv_from(&mut self.buf[..]) {
                Ok(x) => x,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                // A previous send's ICMP port-unreachable surfaces here on some systems.
                Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => continue,
                Err(e) => return Err(e),
            };
            read += 1;
            let now = SigningTime::now();
            self.link
                .receive_datagram_at(&self.buf[..n], now, |r| each(r, from));
        }
        Ok(read)
    }
}
