//! A JPEG's segment structure (ITU-T T.81 annex B), walked without decoding: for
//! the content fingerprint (which leaves the metadata out) and for telling a
//! truncated file from a whole one.

use std::ops::Range;

/// One segment: its marker code and bytes (the marker included). A start of scan
/// runs on over its entropy-coded data up to the next marker.
pub(crate) struct Segment {
    pub marker: u8,
    pub bytes: Range<usize>,
}

/// The segments of a JPEG after its SOI, up to and with EOI. Fill bytes before a
/// marker are skipped; a header's length skips its body (an embedded thumbnail
/// included); in entropy-coded data a marker is 0xFF followed by neither 0x00 nor
/// a restart marker. The walk ends early where the data run out or a length is
/// impossible: `complete` then stays false.
pub(crate) struct Segments<'a> {
    b: &'a [u8],
    i: usize,
    /// EOI was reached.
    pub complete: bool,
    done: bool,
}

impl<'a> Segments<'a> {
    /// `None` where `b` does not start with SOI.
    pub fn new(b: &'a [u8]) -> Option<Self> {
        (b.len() >= 2 && b[0] == 0xFF && b[1] == 0xD8).then_some(Self {
            b,
            i: 2,
            complete: false,
            done: false,
        })
    }
}

impl Iterator for Segments<'_> {
    type Item = Segment;

    fn next(&mut self) -> Option<Segment> {
        if self.done {
            return None;
        }
        self.done = true; // until the segment below is whole
        let b = self.b;
        // The next marker: 0xFF (fill bytes allowed), then its code. Stray bytes
        // between segments, which decoders tolerate, are passed over.
        let mut i = self.i;
        while i < b.len() && b[i] != 0xFF {
            i += 1;
        }
        let start = i;
        while i < b.len() && b[i] == 0xFF {
            i += 1;
        }
        let &marker = b.get(i)?;
        let start = start.max(i - 1);
        i += 1;
        match marker {
            0xD9 => {
                self.complete = true;
                return Some(Segment {
                    marker,
                    bytes: start..i,
                });
            }
            // TEM, RSTn: no length.
            0x01 | 0xD0..=0xD7 => {
                self.i = i;
                self.done = false;
                return Some(Segment {
                    marker,
                    bytes: start..i,
                });
            }
            _ => {}
        }
        let len = u16::from_be_bytes([*b.get(i)?, *b.get(i + 1)?]) as usize;
        if len < 2 || i + len > b.len() {
            return None;
        }
        i += len;
        if marker == 0xDA {
            loop {
                while i < b.len() && b[i] != 0xFF {
                    i += 1;
                }
                match b.get(i + 1) {
                    // The data run out inside the scan.
                    None => {
                        return Some(Segment {
                            marker,
                            bytes: start..b.len(),
                        })
                    }
                    Some(0x00) | Some(0xD0..=0xD7) | Some(0xFF) => i += 1,
                    Some(_) => break,
                }
            }
        }
        self.i = i;
        self.done = false;
        Some(Segment {
            marker,
            bytes: start..i,
        })
    }
}

/// True when a JPEG's data stop before its end-of-image marker (a decoder would
/// fill the missing rows with grey rather than fail). Data after the marker (a
/// motion photo's video) do not count.
pub fn ends_early(b: &[u8]) -> bool {
    let Some(mut walk) = Segments::new(b) else {
        return true;
    };
    walk.by_ref().for_each(drop);
    !walk.complete
}

/// The byte ranges of a JPEG without its metadata segments (APP1, APP13, COM), up
/// to and with the first start of scan and all that follows; `None` where the file
/// is not a JPEG whose markers up to the scan parse.
pub(crate) fn without_metadata(b: &[u8]) -> Option<Vec<&[u8]>> {
    let mut parts = vec![&b[..2]];
    for s in Segments::new(b)? {
        if s.marker == 0xDA {
            parts.push(&b[s.bytes.start..]);
            return Some(parts);
        }
        if !matches!(s.marker, 0xE1 | 0xED | 0xFE) {
            parts.push(&b[s.bytes]);
        }
    }
    None
}
