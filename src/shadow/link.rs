//! MAVLink links for `ustar shadow`: one [`connect`] entry point for live links (UDP, TCP,
//! serial) and recorded `.tlog` files, with a frame decoder that survives garbage.
//!
//! The `mavlink` crate supplies the messages, CRCs and serialisation; the transports here
//! are thin std sockets with read timeouts, so a silent link never blocks the shadow, and
//! the decoder counts (instead of failing on) corrupt, truncated and unknown frames.
//! A `.tlog` record is an 8-byte big-endian UNIX timestamp in microseconds followed by one
//! raw frame; the crate's own `file:` reader ignores those timestamps, so tlogs are read
//! here, through the same decoder.

use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs, UdpSocket};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Receiver;
use std::sync::Arc;
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};

/// Errors opening or using a link.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The address is not one of the accepted forms.
    #[error("bad link address {address:?}: {reason} (forms: udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, tcpout:HOST:PORT, serial:DEVICE:BAUD, file:PATH.tlog)")]
    BadAddress { address: String, reason: String },
    /// The socket, device or file could not be opened.
    #[error("{address}: cannot open: {err}")]
    Open {
        address: String,
        err: std::io::Error,
    },
    /// Reading or writing failed in a way that cannot be retried.
    #[error("{address}: {err}")]
    Io {
        address: String,
        err: std::io::Error,
    },
}

/// Counts kept by the decoder: what arrived and what could not be used.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct DecodeStats {
    /// Bytes received.
    pub bytes: u64,
    /// Frames decoded into a known message.
    pub frames: u64,
    /// Frames with a bad checksum, bad length or cut short (each counted once).
    pub malformed: u64,
    /// Bytes skipped while searching for the next frame start.
    pub skipped_bytes: u64,
    /// Well-formed frames of message ids this dialect does not define (skipped).
    pub unknown_id: u64,
    /// Frames with a valid checksum whose payload did not parse (bad enum value).
    pub unparsable: u64,
}

/// One decoded message with its header and the time it was received.
#[derive(Debug, Clone)]
pub struct Incoming {
    /// Sender system, component and sequence number.
    pub header: MavHeader,
    /// The message; `None` for a frame with a valid checksum whose payload this dialect
    /// cannot parse (kept so that sequence numbers still count it as received).
    pub msg: Option<MavMessage>,
    /// Receive time, seconds: the tlog timestamp for `file:`, else the wall clock since connect.
    pub rx_time: f64,
}

enum Frame {
    Ok {
        header: MavHeader,
        msg: Box<MavMessage>,
        len: usize,
    },
    NeedMore,
    /// Not a usable frame: skip `skip` bytes; `unknown` when it was a well-formed frame of an unknown id.
    Bad {
        skip: usize,
        unknown: bool,
        unparsable: Option<MavHeader>,
    },
}

const V2_HEADER: usize = 10; // magic + 9
const V1_HEADER: usize = 6; // magic + 5

/// Decodes one frame at the start of `buf` (which must begin with a magic byte).
fn decode_frame(buf: &[u8]) -> Frame {
    let magic = buf[0];
    if magic == mavlink::MAV_STX_V2 {
        if buf.len() < V2_HEADER {
            return Frame::NeedMore;
        }
        let plen = buf[1] as usize;
        let signed = buf[2] & 0x01 != 0;
        // any incompatibility flag but signing (such as 32-bit system ids) is refused,
        // so an accepted frame's system id fits a u8
        if buf[2] & !0x01 != 0 {
            return Frame::Bad {
                skip: 1,
                unknown: false,
                unparsable: None,
            };
        }
        let len = V2_HEADER + plen + 2 + if signed { 13 } else { 0 };
        if buf.len() < len {
            return Frame::NeedMore;
        }
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.as_mut_slice()[..len].copy_from_slice(&buf[..len]);
        let id = raw.message_id();
        if !raw.has_valid_crc::<MavMessage>() {
            let unknown = MavMessage::default_message_from_id(id).is_none();
            return Frame::Bad {
                skip: if unknown { len } else { 1 },
                unknown,
                unparsable: None,
            };
        }
        let header = MavHeader {
            system_id: raw.system_id(),
            component_id: raw.component_id(),
            sequence: raw.sequence(),
        };
        parsed(MavlinkVersion::V2, id, raw.payload(), header, len)
    } else {
        if buf.len() < V1_HEADER {
            return Frame::NeedMore;
        }
        let plen = buf[1] as usize;
        let len = V1_HEADER + plen + 2;
        if buf.len() < len {
            return Frame::NeedMore;
        }
        let mut raw = MAVLinkV1MessageRaw::new();
        raw.as_mut_slice()[..len].copy_from_slice(&buf[..len]);
        let id = raw.message_id() as u32;
        if !raw.has_valid_crc::<MavMessage>() {
            let unknown = MavMessage::default_message_from_id(id).is_none();
            return Frame::Bad {
                skip: if unknown { len } else { 1 },
                unknown,
                unparsable: None,
            };
        }
        let header = MavHeader {
            system_id: raw.system_id().into(),
            component_id: raw.component_id(),
            sequence: raw.sequence(),
        };
        parsed(MavlinkVersion::V1, id, raw.payload(), header, len)
    }
}

fn is_magic(b: u8) -> bool {
    b == mavlink::MAV_STX_V2 || b == mavlink::MAV_STX
}

/// A byte-stream frame decoder that resynchronises after garbage.
#[derive(Debug, Default)]
pub struct Decoder {
    buf: Vec<u8>,
    start: usize,
    /// What was decoded and what was skipped.
    pub stats: DecodeStats,
}

impl Decoder {
    /// Appends received bytes.
    pub fn push(&mut self, data: &[u8]) {
        if self.start > 0 && self.start == self.buf.len() {
            self.buf.clear();
            self.start = 0;
        } else if self.start > 1 << 16 {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(data);
        self.stats.bytes += data.len() as u64;
    }

    /// The next complete message, if one is buffered.
    pub fn next_message(&mut self) -> Option<(MavHeader, Option<MavMessage>)> {
        loop {
            let rest = &self.buf[self.start..];
            let Some(off) = rest.iter().position(|&b| is_magic(b)) else {
                self.stats.skipped_bytes += rest.len() as u64;
                self.start = self.buf.len();
                return None;
            };
            self.stats.skipped_bytes += off as u64;
            self.start += off;
            match decode_frame(&self.buf[self.start..]) {
                Frame::Ok { header, msg, len } => {
                    self.start += len;
                    self.stats.frames += 1;
                    return Some((header, Some(*msg)));
                }
                Frame::NeedMore => return None,
                Frame::Bad {
                    skip,
                    unknown,
                    unparsable,
                } => {
                    if unknown {
                        self.stats.unknown_id += 1;
                    } else if let Some(header) = unparsable {
                        self.stats.unparsable += 1;
                        self.start += skip;
                        return Some((header, None));
                    } else {
                        self.stats.malformed += 1;
                        // the skipped magic byte is not counted again as a skipped byte
                    }
                    self.start += skip;
                }
            }
        }
    }

    /// Ends a datagram: a frame cut short at its end is counted as malformed and dropped.
    pub fn end_datagram(&mut self) {
        if self.start < self.buf.len() {
            let rest = &self.buf[self.start..];
            if rest.iter().any(|&b| is_magic(b)) {
                self.stats.malformed += 1;
            } else {
                self.stats.skipped_bytes += rest.len() as u64;
            }
        }
        self.buf.clear();
        self.start = 0;
    }
}

/// Serialises a message as one MAVLink 2 frame.
pub fn encode(header: MavHeader, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(header, msg);
    raw.raw_bytes().to_vec()
}

/// What one [`Link::poll`] returned.
#[derive(Debug)]
pub enum Poll {
    /// Messages that arrived (possibly none before the timeout).
    Messages(Vec<Incoming>),
    /// A recorded file has been read to its end.
    End,
}

/// The parsed form of a link address.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Address {
    /// `udpin:HOST:PORT`: listen; replies go to the last sender.
    UdpIn(String),
    /// `udpout:HOST:PORT`: send to HOST:PORT, receive its replies.
    UdpOut(String),
    /// `tcpin:HOST:PORT`: accept one client at a time.
    TcpIn(String),
    /// `tcpout:HOST:PORT`: connect, and reconnect when the connection drops.
    TcpOut(String),
    /// `serial:DEVICE:BAUD`: reopened after a read error (a USB adapter unplugged and
    /// plugged back in), as a TCP link reconnects.
    Serial(String, u32),
    /// `file:PATH`: a recorded `.tlog`, read once.
    File(PathBuf),
}

impl Address {
    /// Parses an address in the `mavlink` crate's forms.
    pub fn parse(address: &str) -> Result<Address, LinkError> {
        let bad = |reason: &str| LinkError::BadAddress {
            address: address.into(),
            reason: reason.into(),
        };
        let (kind, rest) = address
            .split_once(':')
            .ok_or_else(|| bad("no `kind:` prefix"))?;
        let hostport = |r: &str| -> Result<String, LinkError> {
            let (h, p) = r
                .rsplit_once(':')
                .ok_or_else(|| bad("expected HOST:PORT"))?;
            p.parse::<u16>()
                .map_err(|_| bad("port is not a number 0-65535"))?;
            if h.is_empty() {
                return Err(bad("empty host"));
            }
            Ok(r.to_string())
        };
        Ok(match kind {
            "udpin" => Address::UdpIn(hostport(rest)?),
            "udpout" | "udp" => Address::UdpOut(hostport(rest)?),
            "tcpin" => Address::TcpIn(hostport(rest)?),
            "tcpout" | "tcp" => Address::TcpOut(hostport(rest)?),
            "serial" => {
                let (dev, baud) = rest
                    .rsplit_once(':')
                    .ok_or_else(|| bad("expected DEVICE:BAUD"))?;
                let baud = baud
                    .parse::<u32>()
                    .map_err(|_| bad("baud rate is not a number"))?;
                Address::Serial(dev.to_string(), baud)
            }
            "file" => {
                if rest.is_empty() {
                    return Err(bad("empty path"));
                }
                Address::File(PathBuf::from(rest))
            }
            _ => return Err(bad("unknown kind")),
        })
    }
}

enum Transport {
    UdpIn {
        sock: UdpSocket,
        peer: Option<SocketAddr>,
        rx: Receiver<(Vec<u8>, SocketAddr)>,
    },
    UdpOut {
        sock: UdpSocket,
        peer: Option<SocketAddr>,
        rx: Receiver<(Vec<u8>, SocketAddr)>,
    },
    TcpIn {
        listener: TcpListener,
        client: Option<TcpStream>,
    },
    TcpOut {
        target: String,
        stream: Option<TcpStream>,
        next_try: Instant,
    },
    Serial {
        dev: String,
        baud: u32,
        port: Option<Box<dyn serialport::SerialPort>>,
        next_try: Instant,
    },
    File {
        data: Vec<u8>,
        pos: usize,
        last_ts: Option<u64>,
        realtime: Option<(Instant, u64)>,
    },
}

/// An open link. Every read has a timeout; `send` never blocks for long.
pub struct Link {
    stop: Arc<AtomicBool>,
    /// udpout: replies always go to the configured address.
    fixed_peer: bool,
    address: String,
    transport: Transport,
    decoder: Decoder,
    ready: VecDeque<Incoming>,
    started: Instant,
    /// Times the connection was established: every TCP connect (the first included) and
    /// every reopen of a serial device after a drop.
    pub reconnects: u64,
    /// Frames that could not be sent (no peer yet, or a send error).
    pub send_failures: u64,
}

/// A `file:` recording must be a regular file: a FIFO would block in open, and a device
/// such as /dev/zero (or a link to one) would be read without end.
fn check_tlog_file(path: &std::path::Path) -> std::io::Result<()> {
    ustar_episode::paths::check_regular_file(path)
}

/// Opens a link. `realtime` paces a `file:` recording at its recorded speed (ignored for live links).
pub fn connect(address: &str, realtime: bool) -> Result<Link, LinkError> {
    let stop = Arc::new(AtomicBool::new(false));
    let fixed_peer = address.starts_with("udpout:") || address.starts_with("udp:");
    let open = |e: std::io::Error| LinkError::Open {
        address: address.into(),
        err: e,
    };
    let resolve = |hp: &str| -> Result<SocketAddr, LinkError> {
        hp.to_socket_addrs()
            .map_err(open)?
            .next()
            .ok_or_else(|| LinkError::BadAddress {
                address: address.into(),
                reason: "host does not resolve".into(),
            })
    };
    let transport = match Address::parse(address)? {
        Address::UdpIn(hp) => {
            let sock = UdpSocket::bind(resolve(&hp)?).map_err(open)?;
            let rx = udp_reader(&sock, stop.clone()).map_err(open)?;
            Transport::UdpIn {
                sock,
                peer: None,
                rx,
            }
        }
        Address::UdpOut(hp) => {
            let peer = resolve(&hp)?;
            let local: SocketAddr = if peer.is_ipv4() {
                "0.0.0.0:0".parse().unwrap()
            } else {
                "[::]:0".parse().unwrap()
            };
            let sock = UdpSocket::bind(local).map_err(open)?;
            let rx = udp_reader(&sock, stop.clone()).map_err(open)?;
            Transport::UdpOut {
                sock,
                peer: Some(peer),
                rx,
            }
        }
        Address::TcpIn(hp) => {
            let listener = TcpListener::bind(resolve(&hp)?).map_err(open)?;
            listener.set_nonblocking(true).map_err(open)?;
            Transport::TcpIn {
                listener,
                client: None,
            }
        }
        Address::TcpOut(hp) => {
            resolve(&hp)?;
            Transport::TcpOut {
                target: hp,
                stream: None,
                next_try: Instant::now(),
            }
        }
        Address::Serial(dev, baud) => {
            // The first open must succeed: a wrong device name is an error, not a wait.
            let port = open_serial(&dev, baud).map_err(open)?;
            Transport::Serial {
                dev,
                baud,
                port: Some(port),
                next_try: Instant::now(),
            }
        }
        Address::File(path) => {
            check_tlog_file(&path).map_err(open)?;
            let data = std::fs::read(&path).map_err(open)?;
            Transport::File {
                data,
                pos: 0,
                last_ts: None,
                realtime: realtime.then(|| (Instant::now(), 0)),
            }
        }
    };
    Ok(Link {
        stop,
        fixed_peer,
        address: address.to_string(),
        transport,
        decoder: Decoder::default(),
        ready: VecDeque::new(),
        started: Instant::now(),
        reconnects: 0,
        send_failures: 0,
    })
}

const MAX_BATCH: usize = 512;

impl Link {
    /// True for a recorded file (read-only; runs to its end).
    pub fn is_file(&self) -> bool {
        matches!(self.transport, Transport::File { .. })
    }

    /// Decoder counts so far.
    pub fn stats(&self) -> &DecodeStats {
        &self.decoder.stats
    }

    /// Waits at most `timeout` for data and returns the messages decoded.
    pub fn poll(&mut self, timeout: Duration) -> Result<Poll, LinkError> {
        let now_s = self.started.elapsed().as_secs_f64();
        let mut buf = [0u8; 65536];
        let address = self.address.clone();
        let io = |e: std::io::Error| LinkError::Io {
            address: address.clone(),
            err: e,
        };
        let timeout = timeout.max(Duration::from_millis(1));
        match &mut self.transport {
            Transport::UdpIn { rx, peer, .. } | Transport::UdpOut { rx, peer, .. } => {
                // datagrams come from the reader thread, so a slow prediction never overflows the socket
                let first = match rx.recv_timeout(timeout) {
                    Ok(d) => Some(d),
                    Err(std::sync::mpsc::RecvTimeoutError::Timeout) => None,
                    Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                        return Err(io(std::io::Error::other("the UDP reader stopped")))
                    }
                };
                let mut next = first;
                let mut n = 0;
                while let Some((data, from)) = next {
                    if !matches!(peer, Some(p) if *p == from) && !self.fixed_peer {
                        *peer = Some(from);
                    }
                    self.decoder.push(&data);
                    while let Some((header, msg)) = self.decoder.next_message() {
                        self.ready.push_back(Incoming {
                            header,
                            msg,
                            rx_time: now_s,
                        });
                    }
                    self.decoder.end_datagram();
                    n += 1;
                    next = if n < MAX_BATCH {
                        rx.try_recv().ok()
                    } else {
                        None
                    };
                }
            }
            Transport::TcpIn { listener, client } => {
                if client.is_none() {
                    match listener.accept() {
                        Ok((s, _)) => {
                            s.set_nodelay(true).ok();
                            *client = Some(s);
                            self.reconnects += 1;
                        }
                        Err(e) if is_timeout(&e) => {
                            std::thread::sleep(timeout.min(Duration::from_millis(20)));
                        }
                        Err(e) => return Err(io(e)),
                    }
                }
                if let Some(s) = client {
                    if !read_stream(
                        s,
                        timeout,
                        &mut buf,
                        &mut self.decoder,
                        &mut self.ready,
                        now_s,
                    ) {
                        *client = None;
                    }
                }
            }
            Transport::TcpOut {
                target,
                stream,
                next_try,
            } => {
                if stream.is_none() && Instant::now() >= *next_try {
                    *next_try = Instant::now() + Duration::from_secs(1);
                    if let Ok(addr) = resolve_one(target) {
                        if let Ok(s) = TcpStream::connect_timeout(&addr, Duration::from_millis(500))
                        {
                            s.set_nodelay(true).ok();
                            *stream = Some(s);
                            self.reconnects += 1;
                        }
                    }
                }
                match stream {
                    Some(s) => {
                        if !read_stream(
                            s,
                            timeout,
                            &mut buf,
                            &mut self.decoder,
                            &mut self.ready,
                            now_s,
                        ) {
                            *stream = None;
                        }
                    }
                    None => std::thread::sleep(timeout.min(Duration::from_millis(50))),
                }
            }
            Transport::Serial {
                dev,
                baud,
                port,
                next_try,
            } => {
                if port.is_none() && Instant::now() >= *next_try {
                    *next_try = Instant::now() + Duration::from_secs(1);
                    if let Ok(p) = open_serial(dev, *baud) {
                        *port = Some(p);
                        self.reconnects += 1;
                    }
                }
                match port {
                    Some(p) => {
                        p.set_timeout(timeout).ok();
                        match p.read(&mut buf) {
                            Ok(n) => {
                                self.decoder.push(&buf[..n]);
                                while let Some((header, msg)) = self.decoder.next_message() {
                                    self.ready.push_back(Incoming {
                                        header,
                                        msg,
                                        rx_time: now_s,
                                    });
                                }
                                if n == 0 {
                                    // end of file: the other side hung up
                                    *port = None;
                                }
                            }
                            Err(e) if is_timeout(&e) => {}
                            // unplugged or hung up: reopen later, as TCP reconnects
                            Err(_) => *port = None,
                        }
                    }
                    None => std::thread::sleep(timeout.min(Duration::from_millis(50))),
                }
            }
            Transport::File {
                data,
                pos,
                last_ts,
                realtime,
            } => {
                let n = if self.ready.len() < MAX_BATCH {
                    read_tlog(
                        data,
                        pos,
                        last_ts,
                        &mut self.decoder,
                        &mut self.ready,
                        MAX_BATCH,
                    )
                } else {
                    1
                };
                if n == 0 && self.ready.is_empty() {
                    return Ok(Poll::End);
                }
                if let Some((t0, ts0)) = realtime {
                    if let Some(first) = self.ready.front() {
                        let first_us = (first.rx_time * 1e6) as u64;
                        if *ts0 == 0 {
                            *ts0 = first_us;
                            *t0 = Instant::now();
                        }
                        // release only what is due on the recorded clock
                        let due = Duration::from_micros(first_us.saturating_sub(*ts0));
                        let elapsed = t0.elapsed();
                        if due > elapsed {
                            std::thread::sleep((due - elapsed).min(timeout));
                        }
                        let now_us = *ts0 + t0.elapsed().as_micros() as u64;
                        let mut out = Vec::new();
                        while let Some(m) = self.ready.front() {
                            if (m.rx_time * 1e6) as u64 <= now_us {
                                out.push(self.ready.pop_front().unwrap());
                            } else {
                                break;
                            }
                        }
                        return Ok(Poll::Messages(out));
                    }
                }
            }
        }
        Ok(Poll::Messages(self.ready.drain(..).collect()))
    }

    /// Sends one message. Returns false (and counts it) when it could not be sent.
    pub fn send(&mut self, header: MavHeader, msg: &MavMessage) -> bool {
        let bytes = encode(header, msg);
        let ok = match &mut self.transport {
            Transport::UdpIn { sock, peer, .. } => match peer {
                Some(p) => sock.send_to(&bytes, *p).is_ok(),
                None => false,
            },
            Transport::UdpOut { sock, peer, .. } => match peer {
                Some(p) => sock.send_to(&bytes, *p).is_ok(),
                None => false,
            },
            Transport::TcpIn {
                client: Some(s), ..
            }
            | Transport::TcpOut {
                stream: Some(s), ..
            } => {
                s.set_write_timeout(Some(Duration::from_millis(100))).ok();
                s.write_all(&bytes).is_ok()
            }
            Transport::TcpIn { .. } | Transport::TcpOut { .. } => false,
            Transport::Serial { port: Some(p), .. } => p.write_all(&bytes).is_ok(),
            Transport::Serial { port: None, .. } => false,
            // a recording is read-only: requests are not sent, and that is not a failure
            Transport::File { .. } => return true,
        };
        if !ok {
            self.send_failures += 1;
        }
        ok
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Starts a thread that reads datagrams from a clone of `sock` (100 ms timeout) until `stop`
/// (set when the [`Link`] is dropped).
fn udp_reader(
    sock: &UdpSocket,
    stop: Arc<AtomicBool>,
) -> std::io::Result<Receiver<(Vec<u8>, SocketAddr)>> {
    let s = sock.try_clone()?;
    s.set_read_timeout(Some(Duration::from_millis(100)))?;
    // bounded: a shadow that falls far behind drops datagrams (seen as lost frames) instead of growing without limit
    let (tx, rx) = std::sync::mpsc::sync_channel(1 << 16);
    std::thread::Builder::new()
        .name("ustar-udp-reader".into())
        .spawn(move || {
            let mut buf = vec![0u8; 65536];
            while !stop.load(Ordering::Relaxed) {
                match s.recv_from(&mut buf) {
                    Ok((n, from)) => match tx.try_send((buf[..n].to_vec(), from)) {
                        Ok(()) | Err(std::sync::mpsc::TrySendError::Full(_)) => {}
                        Err(std::sync::mpsc::TrySendError::Disconnected(_)) => break,
                    },
                    Err(e) if is_timeout(&e) || e.kind() == ErrorKind::ConnectionRefused => {}
                    Err(_) => std::thread::sleep(Duration::from_millis(10)),
                }
            }
        })?;
    Ok(rx)
}

/// Opens a serial device with the short read timeout every link read starts from.
fn open_serial(dev: &str, baud: u32) -> std::io::Result<Box<dyn serialport::SerialPort>> {
    serialport::new(dev, baud)
        .timeout(Duration::from_millis(20))
        .open()
        .map_err(|e| std::io::Error::other(e.to_string()))
}

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
    )
}

fn resolve_one(hp: &str) -> std::io::Result<SocketAddr> {
    hp.to_socket_addrs()?
        .next()
        .ok_or_else(|| std::io::Error::other("no address"))
}

/// Reads what a TCP stream has; false when the peer closed or the connection broke.
fn read_stream(
    s: &mut TcpStream,
    timeout: Duration,
    buf: &mut [u8],
    dec: &mut Decoder,
    ready: &mut VecDeque<Incoming>,
    now_s: f64,
) -> bool {
    if s.set_read_timeout(Some(timeout)).is_err() {
        return false;
    }
    match s.read(buf) {
        Ok(0) => false,
        Ok(n) => {
            dec.push(&buf[..n]);
            while let Some((header, msg)) = dec.next_message() {
                ready.push_back(Incoming {
                    header,
                    msg,
                    rx_time: now_s,
                });
            }
            true
        }
        Err(e) if is_timeout(&e) => true,
        Err(_) => false,
    }
}

/// Reads up to `max` tlog records from `data[*pos..]`, resynchronising after a bad record.
/// Returns the number of records consumed (0 at the end of the file).
fn read_tlog(
    data: &[u8],
    pos: &mut usize,
    last_ts: &mut Option<u64>,
    dec: &mut Decoder,
    ready: &mut VecDeque<Incoming>,
    max: usize,
) -> usize {
    let plausible = |ts: u64, last: Option<u64>| match last {
        Some(l) => ts + 60_000_000 >= l && ts <= l + 3_600_000_000,
        None => ts > 0,
    };
    let mut n = 0;
    while n < max && *pos + 8 < data.len() {
        let p = *pos;
        let ts = u64::from_be_bytes(data[p..p + 8].try_into().unwrap());
        let frame = &data[p + 8..];
        if plausible(ts, *last_ts) && is_magic(frame[0]) {
            if let Frame::Ok { header, msg, len } = decode_frame(frame) {
                dec.stats.bytes += (8 + len) as u64;
                dec.stats.frames += 1;
                *pos = p + 8 + len;
                *last_ts = Some(ts);
                ready.push_back(Incoming {
                    header,
                    msg: Some(*msg),
                    rx_time: ts as f64 * 1e-6,
                });
                n += 1;
                continue;
            }
            if let Frame::Bad {
                skip,
                unknown: true,
                ..
            } = decode_frame(frame)
            {
                dec.stats.bytes += (8 + skip) as u64;
                dec.stats.unknown_id += 1;
                *pos = p + 8 + skip;
                *last_ts = Some(ts);
                n += 1;
                continue;
            }
            if let Frame::Bad {
                skip,
                unparsable: Some(header),
                ..
            } = decode_frame(frame)
            {
                dec.stats.bytes += (8 + skip) as u64;
                dec.stats.unparsable += 1;
                *pos = p + 8 + skip;
                *last_ts = Some(ts);
                ready.push_back(Incoming {
                    header,
                    msg: None,
                    rx_time: ts as f64 * 1e-6,
                });
                n += 1;
                continue;
            }
        }
        // a bad or cut record: count it once and search for the next record start
        dec.stats.malformed += 1;
        let mut q = p + 1;
        let mut found = false;
        while q + 9 < data.len() {
            if is_magic(data[q + 8]) {
                let ts = u64::from_be_bytes(data[q..q + 8].try_into().unwrap());
                if plausible(ts, *last_ts) {
                    match decode_frame(&data[q + 8..]) {
                        Frame::Ok { .. } | Frame::Bad { unknown: true, .. } => {
                            found = true;
                            break;
                        }
                        _ => {}
                    }
                }
            }
            q += 1;
        }
        let end = if found { q } else { data.len() };
        dec.stats.skipped_bytes += (end - p) as u64;
        dec.stats.bytes += (end - p) as u64;
        *pos = end;
        n += 1;
    }
    if *pos + 8 >= data.len() && *pos < data.len() {
        // a few trailing bytes that cannot hold a record
        dec.stats.malformed += 1;
        dec.stats.bytes += (data.len() - *pos) as u64;
        *pos = data.len();
        n += 1;
    }
    n
}

/// A frame whose checksum passed, parsed as `version`: the message, or unparsable.
fn parsed(
    version: MavlinkVersion,
    id: u32,
    payload: &[u8],
    header: MavHeader,
    len: usize,
) -> Frame {
    match MavMessage::parse(version, id, payload) {
        Ok(msg) => Frame::Ok {
            header,
            msg: Box::new(msg),
            len,
        },
        Err(_) => Frame::Bad {
            skip: len,
            unknown: false,
            unparsable: Some(header),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{ATTITUDE_DATA, HEARTBEAT_DATA};

    fn att(t: u32) -> MavMessage {
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: t,
            roll: 0.1,
            ..Default::default()
        })
    }
    fn hdr(seq: u8) -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: seq,
        }
    }

    #[test]
    fn decoder_resyncs_after_garbage_and_corruption() {
        let mut d = Decoder::default();
        let a = encode(hdr(0), &att(10));
        let mut bad = encode(hdr(1), &att(20));
        let k = bad.len() - 3;
        bad[k] ^= 0x55; // corrupt the payload: bad CRC
        let c = encode(hdr(2), &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
        let mut stream = vec![0x00, 0x13, 0xFD]; // junk, including a false magic at the end
        stream.extend(&a);
        stream.extend(&bad);
        stream.extend(&c[..5]);
        d.push(&stream);
        let mut got = Vec::new();
        while let Some((h, _)) = d.next_message() {
            got.push(h.sequence);
        }
        d.push(&c[5..]);
        while let Some((h, _)) = d.next_message() {
            got.push(h.sequence);
        }
        assert_eq!(got, vec![0, 2]);
        assert!(d.stats.malformed >= 2, "{:?}", d.stats);
    }

    #[test]
    fn datagram_cut_short_counts_as_malformed() {
        let mut d = Decoder::default();
        let a = encode(hdr(0), &att(10));
        d.push(&a[..a.len() - 4]);
        assert!(d.next_message().is_none());
        d.end_datagram();
        assert_eq!(d.stats.malformed, 1);
        d.push(&a);
        assert!(d.next_message().is_some());
    }

    #[test]
    fn tlog_reader_keeps_timestamps_and_skips_a_corrupt_record() {
        let mut data = Vec::new();
        for (i, ts) in [1_000_000u64, 1_020_000, 1_040_000].iter().enumerate() {
            data.extend(ts.to_be_bytes());
            let mut f = encode(hdr(i as u8), &att(i as u32 * 20));
            if i == 1 {
                let k = f.len() - 1;
                f[k] ^= 0xFF;
            }
            data.extend(f);
        }
        let (mut pos, mut last, mut dec, mut ready) =
            (0, None, Decoder::default(), VecDeque::new());
        while read_tlog(&data, &mut pos, &mut last, &mut dec, &mut ready, 10) > 0 {}
        let ts: Vec<f64> = ready.iter().map(|m| m.rx_time).collect();
        assert_eq!(ts, vec![1.0, 1.04]);
        assert_eq!(dec.stats.malformed, 1);
    }

    #[test]
    fn address_forms() {
        assert_eq!(
            Address::parse("udpin:127.0.0.1:14550").unwrap(),
            Address::UdpIn("127.0.0.1:14550".into())
        );
        assert_eq!(
            Address::parse("serial:/dev/ttyACM0:57600").unwrap(),
            Address::Serial("/dev/ttyACM0".into(), 57600)
        );
        assert!(Address::parse("udpin:127.0.0.1").is_err());
        assert!(Address::parse("bogus:1:2").is_err());
        assert!(matches!(
            Address::parse("file:x.tlog").unwrap(),
            Address::File(_)
        ));
    }
}
