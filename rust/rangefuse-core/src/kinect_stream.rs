//! Kinect v1 isochronous stream assembly: packets (bytes) -> frames, and the packed depth
//! formats -> `u16` pixels.
//!
//! Facts used (from libfreenect 0.7.5's `src/cameras.c`, `src/usb_libusb10.c` and
//! `src/freenect_internal.h`):
//!
//! - every packet starts with a 12-byte header: magic `"RB"`, a padding byte, a flag byte
//!   (stream base 0x70 depth / 0x80 video, OR-ed with the position: 1 start, 2 middle, 5 end),
//!   an unknown byte, a sequence number (`u8`, +1 per packet, wrapping), two unknown bytes and
//!   a little-endian `u32` timestamp;
//! - the payload of the *n*-th packet of a frame goes to byte `n * payload_len` of the frame,
//!   with `payload_len` 1748 for depth and 1908 for video; packets shorter than 12 bytes are
//!   ignored; the frame's timestamp is its end packet's;
//! - depth is packed MSB first: 11 bits per pixel (8 pixels in 11 bytes) or 10 bits (4 pixels
//!   in 5 bytes), row-major; 2047 means "no reading".
//!
//! Stricter than libfreenect (which tolerates up to five lost packets and zero-fills them):
//! any sequence gap, a flag out of place, a payload past the frame's end or a frame that ends
//! short drops the frame being assembled and counts it, so no frame with missing bytes is
//! ever returned.

use crate::error::{Error, Result};

/// Length of the header in front of every stream packet, bytes.
pub const HEADER_LEN: usize = 12;
/// Payload bytes of a full depth packet (1760 on the wire minus the header).
pub const DEPTH_PAYLOAD_LEN: usize = 1748;
/// Payload bytes of a full video packet (1920 on the wire minus the header).
pub const VIDEO_PAYLOAD_LEN: usize = 1908;
/// The raw value that means "no reading" in 11-bit depth.
pub const DEPTH_11BIT_INVALID: u16 = 2047;

/// Position codes OR-ed onto a stream's flag base.
const POS_START: u8 = 0x01;
const POS_MIDDLE: u8 = 0x02;
const POS_END: u8 = 0x05;

/// Which isochronous stream packets belong to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamKind {
    /// Endpoint 0x82, flag base 0x70, 1748 payload bytes per packet.
    Depth,
    /// Endpoint 0x81 (Bayer, IR, UYVY), flag base 0x80, 1908 payload bytes per packet.
    Video,
}

impl StreamKind {
    /// The flag byte's stream base (0x70 or 0x80).
    pub fn flag_base(self) -> u8 {
        match self {
            StreamKind::Depth => 0x70,
            StreamKind::Video => 0x80,
        }
    }

    /// Payload bytes of a full packet (1748 or 1908).
    pub fn payload_len(self) -> usize {
        match self {
            StreamKind::Depth => DEPTH_PAYLOAD_LEN,
            StreamKind::Video => VIDEO_PAYLOAD_LEN,
        }
    }
}

/// The fields of a packet header that assembly uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PacketHeader {
    /// Stream base OR position (e.g. 0x71 = depth start).
    pub flag: u8,
    /// Sequence number, +1 per packet, wrapping at 256.
    pub seq: u8,
    /// Device clock (little-endian `u32` at bytes 8..12).
    pub timestamp: u32,
}

/// Parses the 12-byte header; `None` if the packet is shorter than 12 bytes or lacks `"RB"`.
///
/// ```
/// use rangefuse_core::kinect_stream::parse_header;
/// let p = [b'R', b'B', 0, 0x71, 0, 7, 0, 0, 1, 0, 0, 0];
/// let h = parse_header(&p).unwrap();
/// assert_eq!((h.flag, h.seq, h.timestamp), (0x71, 7, 1));
/// assert!(parse_header(&p[..11]).is_none());
/// ```
pub fn parse_header(packet: &[u8]) -> Option<PacketHeader> {
    let h = packet.get(..HEADER_LEN)?;
    if h[0] != b'R' || h[1] != b'B' {
        return None;
    }
    Some(PacketHeader {
        flag: h[3],
        seq: h[5],
        timestamp: u32::from_le_bytes([h[8], h[9], h[10], h[11]]),
    })
}

/// Counters of what an assembler has seen; all counts since it was built.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamStats {
    /// Packets pushed (any length).
    pub packets: u64,
    /// Packets shorter than the header (empty isochronous slots): ignored, as libfreenect does.
    pub empty_packets: u64,
    /// Packets without the `"RB"` magic or with another stream's flag base.
    pub bad_packets: u64,
    /// Packets skipped while waiting for a start packet.
    pub unsynced_packets: u64,
    /// Packets missing according to the sequence numbers.
    pub lost_packets: u64,
    /// Frames returned whole.
    pub frames: u64,
    /// Frames begun and then dropped (a gap, a misplaced flag, an overlong or short frame).
    pub dropped_frames: u64,
}

/// A whole frame: its packed bytes and the device timestamp of its end packet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AssembledFrame {
    /// Exactly `frame_len` bytes, in the stream's packed format.
    pub data: Vec<u8>,
    /// The end packet's timestamp (device clock).
    pub timestamp: u32,
}

/// Builds frames from the packets of one stream, in arrival order.
///
/// ```
/// use rangefuse_core::kinect_stream::{FrameAssembler, StreamKind};
/// // A 16-byte "frame" in two depth packets: start (12 + 10 bytes is too short for a full
/// // packet, so use a tiny payload length through `with_payload_len`).
/// let mut a = FrameAssembler::with_payload_len(StreamKind::Depth, 16, 8).unwrap();
/// let hdr = |flag: u8, seq: u8| vec![b'R', b'B', 0, flag, 0, seq, 0, 0, 9, 0, 0, 0];
/// let mut p0 = hdr(0x71, 3);
/// p0.extend_from_slice(&[1; 8]);
/// let mut p1 = hdr(0x75, 4);
/// p1.extend_from_slice(&[2; 8]);
/// assert!(a.push(&p0).is_none());
/// let f = a.push(&p1).unwrap();
/// assert_eq!(f.data, [[1u8; 8], [2u8; 8]].concat());
/// assert_eq!(f.timestamp, 9);
/// ```
#[derive(Debug, Clone)]
pub struct FrameAssembler {
    kind: StreamKind,
    frame_len: usize,
    payload_len: usize,
    buf: Vec<u8>,
    filled: usize,
    in_frame: bool,
    next_packet: usize,
    last_seq: Option<u8>,
    stats: StreamStats,
}

impl FrameAssembler {
    /// An assembler for frames of `frame_len` bytes (e.g. 422 400 for 640x480 11-bit depth,
    /// 307 200 for 640x480 Bayer) with the stream's standard packet payload.
    ///
    /// ```
    /// use rangefuse_core::kinect_stream::{FrameAssembler, StreamKind};
    /// assert!(FrameAssembler::new(StreamKind::Depth, 422_400).is_ok());
    /// assert!(FrameAssembler::new(StreamKind::Depth, 0).is_err());
    /// ```
    pub fn new(kind: StreamKind, frame_len: usize) -> Result<Self> {
        Self::with_payload_len(kind, frame_len, kind.payload_len())
    }

    /// As [`FrameAssembler::new`] with another payload length per full packet (bytes, > 0).
    ///
    /// ```
    /// use rangefuse_core::kinect_stream::{FrameAssembler, StreamKind};
    /// assert!(FrameAssembler::with_payload_len(StreamKind::Video, 100, 0).is_err());
    /// ```
    pub fn with_payload_len(
        kind: StreamKind,
        frame_len: usize,
        payload_len: usize,
    ) -> Result<Self> {
        if frame_len == 0 || frame_len > (1 << 26) {
            return Err(Error::InvalidParameter {
                arg: "frame_len",
                value: frame_len as f64,
                expected: "in 1..=2^26 bytes",
            });
        }
        if payload_len == 0 || payload_len > 65_536 {
            return Err(Error::InvalidParameter {
                arg: "payload_len",
                value: payload_len as f64,
                expected: "in 1..=65536 bytes",
            });
        }
        Ok(Self {
            kind,
            frame_len,
            payload_len,
            buf: vec![0; frame_len],
            filled: 0,
            in_frame: false,
            next_packet: 0,
            last_seq: None,
            stats: StreamStats::default(),
        })
    }

    /// The stream this assembler accepts.
    ///
    /// ```
    /// use rangefuse_core::kinect_stream::{FrameAssembler, StreamKind};
    /// let a = FrameAssembler::new(StreamKind::Video, 307_200).unwrap();
    /// assert_eq!(a.kind(), StreamKind::Video);
    /// ```
    pub fn kind(&self) -> StreamKind {
        self.kind
    }

    /// Bytes of one frame.
    ///
    /// ```
    /// use rangefuse_core::kinect_stream::{FrameAssembler, StreamKind};
    /// assert_eq!(FrameAssembler::new(StreamKind::Video, 307_200).unwrap().frame_len(), 307_200);
    /// ```
    pub fn frame_len(&self) -> usize {
        self.frame_len
    }

    /// The counters so far.
    ///
    /// ```
    /// use rangefuse_core::kinect_stream::{FrameAssembler, StreamKind};
    /// let mut a = FrameAssembler::new(StreamKind::Depth, 422_400).unwrap();
    /// a.push(&[0u8; 4]);
    /// assert_eq!(a.stats().empty_packets, 1);
    /// ```
    pub fn stats(&self) -> StreamStats {
        self.stats
    }

    fn drop_frame(&mut self) {
        if self.in_frame {
            self.stats.dropped_frames += 1;
        }
        self.in_frame = false;
        self.filled = 0;
        self.next_packet = 0;
    }

    /// Takes one packet (header and payload, as the isochronous transfer delivered it);
    /// returns the frame it completes, if any.
    ///
    /// ```
    /// use rangefuse_core::kinect_stream::{FrameAssembler, StreamKind};
    /// let mut a = FrameAssembler::new(StreamKind::Depth, 422_400).unwrap();
    /// // A video packet on the depth stream is counted as bad and ignored.
    /// assert!(a.push(&[b'R', b'B', 0, 0x81, 0, 0, 0, 0, 0, 0, 0, 0]).is_none());
    /// assert_eq!(a.stats().bad_packets, 1);
    /// ```
    pub fn push(&mut self, packet: &[u8]) -> Option<AssembledFrame> {
        self.stats.packets += 1;
        if packet.len() < HEADER_LEN {
            self.stats.empty_packets += 1;
            return None;
        }
        let Some(h) = parse_header(packet) else {
            self.stats.bad_packets += 1;
            return None;
        };
        if h.flag & 0xF0 != self.kind.flag_base() {
            self.stats.bad_packets += 1;
            return None;
        }
        let pos = h.flag & 0x0F;
        if !matches!(pos, POS_START | POS_MIDDLE | POS_END) {
            self.stats.bad_packets += 1;
            return None;
        }
        if let Some(last) = self.last_seq {
            let gap = h.seq.wrapping_sub(last).wrapping_sub(1);
            if gap != 0 {
                // Reordered packets look like a large forward gap: either way bytes are
                // missing from the frame being built. A gap of 255 is a repeated packet.
                self.stats.lost_packets += u64::from(gap);
                self.drop_frame();
            }
        }
        self.last_seq = Some(h.seq);
        if pos == POS_START {
            // A start while a frame is open: the old frame lost its end.
            self.drop_frame();
            self.in_frame = true;
        } else if !self.in_frame {
            self.stats.unsynced_packets += 1;
            return None;
        }
        let payload = &packet[HEADER_LEN..];
        let offset = self.next_packet * self.payload_len;
        let end = offset + payload.len();
        // Every packet but the end one must carry a full payload, and nothing may run past the
        // frame.
        if end > self.frame_len || (pos != POS_END && payload.len() != self.payload_len) {
            self.drop_frame();
            return None;
        }
        self.buf[offset..end].copy_from_slice(payload);
        self.filled = end;
        self.next_packet += 1;
        if pos != POS_END {
            return None;
        }
        let complete = self.filled == self.frame_len;
        if !complete {
            self.drop_frame();
            return None;
        }
        self.in_frame = false;
        self.filled = 0;
        self.next_packet = 0;
        self.stats.frames += 1;
        Some(AssembledFrame { data: self.buf.clone(), timestamp: h.timestamp })
    }

    /// Takes every packet of an isochronous transfer buffer: packet `i` sits at byte
    /// `i * slot_len` and is `lengths[i]` bytes long (libusb's layout). Returns the frames
    /// completed, in order.
    ///
    /// ```
    /// use rangefuse_core::kinect_stream::{FrameAssembler, StreamKind};
    /// let mut a = FrameAssembler::new(StreamKind::Depth, 422_400).unwrap();
    /// assert!(a.push_slots(&[0u8; 64], 32, &[0, 40]).is_err()); // 40 > slot
    /// ```
    pub fn push_slots(
        &mut self,
        buffer: &[u8],
        slot_len: usize,
        lengths: &[usize],
    ) -> Result<Vec<AssembledFrame>> {
        if slot_len == 0 {
            return Err(Error::InvalidParameter { arg: "slot_len", value: 0.0, expected: "> 0" });
        }
        if let Some(&len) = lengths.iter().find(|&&l| l > slot_len) {
            return Err(Error::InvalidParameter {
                arg: "lengths",
                value: len as f64,
                expected: "each <= slot_len",
            });
        }
        let mut out = Vec::new();
        for (i, &len) in lengths.iter().enumerate() {
            let start = i * slot_len;
            let Some(packet) = buffer.get(start..start + len) else {
                return Err(Error::ShapeMismatch {
                    arg: "buffer",
                    expected: format!("at least {} bytes", start + len),
                    got: format!("{} bytes", buffer.len()),
                });
            };
            if let Some(f) = self.push(packet) {
                out.push(f);
            }
        }
        Ok(out)
    }
}

/// Unpacks MSB-first 11-bit depth (8 pixels in 11 bytes) into `u16` values 0..=2047.
///
/// `data` must hold `n_pixels * 11 / 8` bytes and `n_pixels` must be a multiple of 8.
///
/// ```
/// use rangefuse_core::kinect_stream::unpack_11bit;
/// // 8 pixels, all 2047: eleven 0xFF bytes.
/// assert_eq!(unpack_11bit(&[0xFF; 11], 8).unwrap(), vec![2047u16; 8]);
/// // Pixel 0 = 1 (bits 00000000 001...), the rest 0.
/// let mut d = [0u8; 11];
/// d[1] = 0b0010_0000;
/// assert_eq!(unpack_11bit(&d, 8).unwrap()[0], 1);
/// ```
pub fn unpack_11bit(data: &[u8], n_pixels: usize) -> Result<Vec<u16>> {
    check_packed(data, n_pixels, 8, 11)?;
    let mut out = vec![0u16; n_pixels];
    for (r, p) in data.chunks_exact(11).zip(out.chunks_exact_mut(8)) {
        let r: [u16; 11] = std::array::from_fn(|i| u16::from(r[i]));
        // libfreenect's unrolled unpacking of one 11-byte group (src/cameras.c).
        p[0] = (r[0] << 3) | (r[1] >> 5);
        p[1] = ((r[1] << 6) | (r[2] >> 2)) & 0x7FF;
        p[2] = ((r[2] << 9) | (r[3] << 1) | (r[4] >> 7)) & 0x7FF;
        p[3] = ((r[4] << 4) | (r[5] >> 4)) & 0x7FF;
        p[4] = ((r[5] << 7) | (r[6] >> 1)) & 0x7FF;
        p[5] = ((r[6] << 10) | (r[7] << 2) | (r[8] >> 6)) & 0x7FF;
        p[6] = ((r[8] << 5) | (r[9] >> 3)) & 0x7FF;
        p[7] = ((r[9] << 8) | r[10]) & 0x7FF;
    }
    Ok(out)
}

/// Unpacks MSB-first 10-bit data (4 pixels in 5 bytes; the Kinect's 10-bit depth and IR) into
/// `u16` values 0..=1023.
///
/// ```
/// use rangefuse_core::kinect_stream::unpack_10bit;
/// // 0x3FF, 0, 0x3FF, 1 -> 11111111 11000000 00001111 11111100 00000001
/// let d = [0xFF, 0xC0, 0x0F, 0xFC, 0x01];
/// assert_eq!(unpack_10bit(&d, 4).unwrap(), vec![1023, 0, 1023, 1]);
/// ```
pub fn unpack_10bit(data: &[u8], n_pixels: usize) -> Result<Vec<u16>> {
    check_packed(data, n_pixels, 4, 5)?;
    let mut out = vec![0u16; n_pixels];
    for (r, p) in data.chunks_exact(5).zip(out.chunks_exact_mut(4)) {
        let r: [u16; 5] = std::array::from_fn(|i| u16::from(r[i]));
        p[0] = (r[0] << 2) | (r[1] >> 6);
        p[1] = ((r[1] << 4) | (r[2] >> 4)) & 0x3FF;
        p[2] = ((r[2] << 6) | (r[3] >> 2)) & 0x3FF;
        p[3] = ((r[3] << 8) | r[4]) & 0x3FF;
    }
    Ok(out)
}

fn check_packed(data: &[u8], n_pixels: usize, group_px: usize, group_bytes: usize) -> Result<()> {
    if !n_pixels.is_multiple_of(group_px) {
        return Err(Error::InvalidParameter {
            arg: "n_pixels",
            value: n_pixels as f64,
            expected: if group_px == 8 { "a multiple of 8" } else { "a multiple of 4" },
        });
    }
    let want = n_pixels / group_px * group_bytes;
    if data.len() != want {
        return Err(Error::ShapeMismatch {
            arg: "data",
            expected: format!("{want} bytes"),
            got: format!("{} bytes", data.len()),
        });
    }
    Ok(())
}

/// Packs `u16` values (low `bits` bits, `bits` 10 or 11) MSB first: the inverse of the
/// unpackers, for simulated devices and tests.
///
/// ```
/// use rangefuse_core::kinect_stream::{pack_bits, unpack_11bit};
/// let v: Vec<u16> = (0..16).map(|i| i * 127).collect();
/// assert_eq!(unpack_11bit(&pack_bits(&v, 11).unwrap(), 16).unwrap(), v);
/// ```
pub fn pack_bits(values: &[u16], bits: u32) -> Result<Vec<u8>> {
    if bits != 10 && bits != 11 {
        return Err(Error::InvalidParameter {
            arg: "bits",
            value: f64::from(bits),
            expected: "10 or 11",
        });
    }
    let group = if bits == 11 { 8 } else { 4 };
    if !values.len().is_multiple_of(group) {
        return Err(Error::InvalidParameter {
            arg: "values",
            value: values.len() as f64,
            expected: if bits == 11 { "a multiple of 8 long" } else { "a multiple of 4 long" },
        });
    }
    if let Some(&v) = values.iter().find(|&&v| u32::from(v) >= (1 << bits)) {
        return Err(Error::InvalidParameter {
            arg: "values",
            value: f64::from(v),
            expected: "below 2^bits",
        });
    }
    let mut out = Vec::with_capacity(values.len() * bits as usize / 8);
    let (mut acc, mut n) = (0u32, 0u32);
    for &v in values {
        acc = (acc << bits) | u32::from(v);
        n += bits;
        while n >= 8 {
            n -= 8;
            out.push((acc >> n) as u8);
        }
        acc &= (1 << n) - 1;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn packets(kind: StreamKind, frame: &[u8], seq0: u8, ts: u32) -> Vec<Vec<u8>> {
        let pl = kind.payload_len();
        let chunks: Vec<&[u8]> = frame.chunks(pl).collect();
        let n = chunks.len();
        chunks
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let pos = if i == 0 {
                    POS_START
                } else if i == n - 1 {
                    POS_END
                } else {
                    POS_MIDDLE
                };
                let seq = seq0.wrapping_add(i as u8);
                let t = ts.to_le_bytes();
                let mut p = vec![b'R', b'B', 0, kind.flag_base() | pos, 0, seq, 0, 0];
                p.extend_from_slice(&t);
                p.extend_from_slice(c);
                p
            })
            .collect()
    }

    fn frame_bytes(len: usize, salt: u8) -> Vec<u8> {
        (0..len).map(|i| (i as u8).wrapping_mul(31).wrapping_add(salt)).collect()
    }

    #[test]
    fn depth_frame_is_242_packets_and_round_trips() {
        let f = frame_bytes(422_400, 1);
        let ps = packets(StreamKind::Depth, &f, 250, 77);
        assert_eq!(ps.len(), 242);
        assert_eq!(ps[241].len() - HEADER_LEN, 1132);
        let mut a = FrameAssembler::new(StreamKind::Depth, f.len()).unwrap();
        let mut got = None;
        for p in &ps {
            if let Some(fr) = a.push(p) {
                got = Some(fr);
            }
        }
        let got = got.unwrap();
        assert_eq!(got.data, f);
        assert_eq!(got.timestamp, 77);
        assert_eq!(a.stats().frames, 1);
    }

    #[test]
    fn a_lost_packet_drops_the_frame_and_the_next_one_arrives() {
        let f0 = frame_bytes(307_200, 2);
        let f1 = frame_bytes(307_200, 3);
        let mut ps = packets(StreamKind::Video, &f0, 0, 1);
        assert_eq!(ps.len(), 162);
        ps.extend(packets(StreamKind::Video, &f1, 162, 2));
        ps.remove(50);
        let mut a = FrameAssembler::new(StreamKind::Video, f0.len()).unwrap();
        let frames: Vec<_> = ps.iter().filter_map(|p| a.push(p)).collect();
        assert_eq!(frames.len(), 1);
        assert_eq!(frames[0].data, f1);
        let s = a.stats();
        assert_eq!((s.dropped_frames, s.lost_packets, s.frames), (1, 1, 1));
    }

    #[test]
    fn reordering_drops_and_resyncs() {
        let f = frame_bytes(422_400, 5);
        let mut ps = packets(StreamKind::Depth, &f, 0, 1);
        ps.swap(10, 11);
        let mut more = packets(StreamKind::Depth, &f, 242, 2);
        ps.append(&mut more);
        let mut a = FrameAssembler::new(StreamKind::Depth, f.len()).unwrap();
        let frames: Vec<_> = ps.iter().filter_map(|p| a.push(p)).collect();
        assert_eq!(frames.len(), 1);
        assert_eq!(frames[0].timestamp, 2);
        assert_eq!(a.stats().dropped_frames, 1);
        // Packets before the next start are counted as unsynced, not returned.
        assert!(a.stats().unsynced_packets > 200);
    }

    #[test]
    fn corrupt_and_truncated_packets_never_yield_a_frame() {
        let f = frame_bytes(422_400, 9);
        let mut a = FrameAssembler::new(StreamKind::Depth, f.len()).unwrap();
        let mut ps = packets(StreamKind::Depth, &f, 0, 1);
        ps[100][0] = b'X'; // bad magic
        assert!(ps.iter().all(|p| a.push(p).is_none()));
        let mut ps = packets(StreamKind::Depth, &f, 242, 1);
        ps[100].truncate(500); // a short middle packet
        assert!(ps.iter().all(|p| a.push(p).is_none()));
        let mut ps = packets(StreamKind::Depth, &f, 0, 1);
        ps[241].truncate(100); // a short end: the frame is incomplete
        assert!(ps.iter().all(|p| a.push(p).is_none()));
        assert_eq!(a.stats().frames, 0);
        assert_eq!(a.stats().dropped_frames, 3);
        assert_eq!(a.stats().bad_packets, 1);
    }

    #[test]
    fn push_slots_matches_push() {
        let f = frame_bytes(307_200, 4);
        let ps = packets(StreamKind::Video, &f, 9, 3);
        let slot = 1920;
        let mut buf = vec![0u8; ps.len() * slot];
        let mut lens = Vec::new();
        for (i, p) in ps.iter().enumerate() {
            buf[i * slot..i * slot + p.len()].copy_from_slice(p);
            lens.push(p.len());
        }
        let mut a = FrameAssembler::new(StreamKind::Video, f.len()).unwrap();
        let frames = a.push_slots(&buf, slot, &lens).unwrap();
        assert_eq!(frames.len(), 1);
        assert_eq!(frames[0].data, f);
        assert!(a.push_slots(&buf[..100], slot, &lens).is_err());
    }

    #[test]
    fn unpack_matches_a_generic_msb_first_reader() {
        let vals: Vec<u16> =
            (0..640u32 * 8).map(|i| (i.wrapping_mul(2654435761) >> 21) as u16 & 0x7FF).collect();
        let packed = pack_bits(&vals, 11).unwrap();
        assert_eq!(packed.len(), vals.len() * 11 / 8);
        // Generic reader: bit k of the stream is bit 7 - k % 8 of byte k / 8.
        let bit = |k: usize| u16::from(packed[k / 8] >> (7 - k % 8) & 1);
        for (i, v) in unpack_11bit(&packed, vals.len()).unwrap().iter().enumerate() {
            let g = (0..11).fold(0u16, |acc, b| (acc << 1) | bit(i * 11 + b));
            assert_eq!(*v, g);
            assert_eq!(*v, vals[i]);
        }
        let v10: Vec<u16> = vals.iter().map(|v| v & 0x3FF).collect();
        assert_eq!(unpack_10bit(&pack_bits(&v10, 10).unwrap(), v10.len()).unwrap(), v10);
        assert!(unpack_11bit(&packed[1..], vals.len()).is_err());
        assert!(unpack_11bit(&packed, 7).is_err());
        assert!(pack_bits(&[2048; 8], 11).is_err());
    }
}
