//! Frames as `foxglove.RawImage` (protobuf), the image schema generic MCAP viewers show.
//!
//! The schema is the one Foxglove publishes; its `FileDescriptorSet` and the messages are
//! encoded here by hand (seven fields), which spares the recording a protobuf toolchain.

/// Schema name, encodings and image encoding of every frame channel.
pub const SCHEMA_NAME: &str = "foxglove.RawImage";
pub const SCHEMA_ENCODING: &str = "protobuf";
pub const MESSAGE_ENCODING: &str = "protobuf";
pub const MONO8: &str = "mono8";

/// One Mono8 image, borrowed or owned.
#[derive(Clone, Debug, PartialEq)]
pub struct RawImage<'a> {
    pub timestamp_ns: i64,
    /// The coordinate frame's name: the camera.
    pub frame_id: &'a str,
    pub width: u32,
    pub height: u32,
    pub encoding: &'a str,
    pub step: u32,
    pub data: &'a [u8],
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ImageError {
    #[error("RawImage: truncated at byte {at}")]
    Truncated { at: usize },
    #[error("RawImage: field {field} has wire type {wire}, expected {expected}")]
    WireType {
        field: u64,
        wire: u64,
        expected: u64,
    },
    #[error("RawImage: field {field} is not UTF-8")]
    Utf8 { field: u64 },
    #[error("RawImage: {width}x{height} step {step} does not fit {len} bytes of data")]
    Size {
        width: u32,
        height: u32,
        step: u32,
        len: usize,
    },
}

const VARINT: u64 = 0;
const LEN: u64 = 2;
const FIXED32: u64 = 5;

fn put_varint(out: &mut Vec<u8>, mut value: u64) {
    while value >= 0x80 {
        out.push((value as u8) | 0x80);
        value >>= 7;
    }
    out.push(value as u8);
}

fn put_tag(out: &mut Vec<u8>, field: u64, wire: u64) {
    put_varint(out, (field << 3) | wire);
}

fn put_bytes(out: &mut Vec<u8>, field: u64, bytes: &[u8]) {
    put_tag(out, field, LEN);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

fn put_fixed32(out: &mut Vec<u8>, field: u64, value: u32) {
    put_tag(out, field, FIXED32);
    out.extend_from_slice(&value.to_le_bytes());
}

fn put_uint(out: &mut Vec<u8>, field: u64, value: u64) {
    put_tag(out, field, VARINT);
    put_varint(out, value);
}

impl RawImage<'_> {
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.data.len() + 64);
        let mut stamp = Vec::new();
        let seconds = self.timestamp_ns.div_euclid(1_000_000_000);
        let nanos = self.timestamp_ns.rem_euclid(1_000_000_000);
        // int64 / int32 varints: two's complement, so a negative second is ten bytes.
        put_uint(&mut stamp, 1, seconds as u64);
        put_uint(&mut stamp, 2, nanos as u64);
        put_bytes(&mut out, 1, &stamp);
        put_fixed32(&mut out, 2, self.width);
        put_fixed32(&mut out, 3, self.height);
        put_bytes(&mut out, 4, self.encoding.as_bytes());
        put_fixed32(&mut out, 5, self.step);
        put_bytes(&mut out, 7, self.frame_id.as_bytes());
        // Data last: a cut anywhere leaves too few pixels, never a shorter valid image.
        put_bytes(&mut out, 6, self.data);
        out
    }

    pub fn decode(bytes: &[u8]) -> Result<RawImage<'_>, ImageError> {
        let mut image = RawImage {
            timestamp_ns: 0,
            frame_id: "",
            width: 0,
            height: 0,
            encoding: "",
            step: 0,
            data: &[],
        };
        let mut reader = Reader { bytes, at: 0 };
        while !reader.done() {
            let tag = reader.varint()?;
            let (field, wire) = (tag >> 3, tag & 7);
            match (field, wire) {
                (1, LEN) => {
                    let mut inner = Reader {
                        bytes: reader.len_delimited()?,
                        at: 0,
                    };
                    let (mut seconds, mut nanos) = (0i64, 0i64);
                    while !inner.done() {
                        let tag = inner.varint()?;
                        match (tag >> 3, tag & 7) {
                            (1, VARINT) => seconds = inner.varint()? as i64,
                            (2, VARINT) => nanos = i64::from(inner.varint()? as i32),
                            (_, wire) => inner.skip(wire)?,
                        }
                    }
                    image.timestamp_ns = seconds * 1_000_000_000 + nanos;
                }
                (2, FIXED32) => image.width = reader.fixed32()?,
                (3, FIXED32) => image.height = reader.fixed32()?,
                (5, FIXED32) => image.step = reader.fixed32()?,
                (4, LEN) => image.encoding = reader.string(field)?,
                (7, LEN) => image.frame_id = reader.string(field)?,
                (6, LEN) => image.data = reader.len_delimited()?,
                (2 | 3 | 5, wire) => {
                    return Err(ImageError::WireType {
                        field,
                        wire,
                        expected: FIXED32,
                    });
                }
                (1 | 4 | 6 | 7, wire) => {
                    return Err(ImageError::WireType {
                        field,
                        wire,
                        expected: LEN,
                    });
                }
                (_, wire) => reader.skip(wire)?,
            }
        }
        let needed = image.step as usize * image.height as usize;
        if image.width == 0
            || image.height == 0
            || image.step < image.width
            || image.data.len() < needed
        {
            return Err(ImageError::Size {
                width: image.width,
                height: image.height,
                step: image.step,
                len: image.data.len(),
            });
        }
        Ok(image)
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn done(&self) -> bool {
        self.at >= self.bytes.len()
    }

    fn varint(&mut self) -> Result<u64, ImageError> {
        let mut value = 0u64;
        for shift in (0..64).step_by(7) {
            let byte = *self
                .bytes
                .get(self.at)
                .ok_or(ImageError::Truncated { at: self.at })?;
            self.at += 1;
            value |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                return Ok(value);
            }
        }
        Err(ImageError::Truncated { at: self.at })
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], ImageError> {
        let end = self
            .at
            .checked_add(n)
            .filter(|end| *end <= self.bytes.len())
            .ok_or(ImageError::Truncated { at: self.at })?;
        let slice = &self.bytes[self.at..end];
        self.at = end;
        Ok(slice)
    }

    fn len_delimited(&mut self) -> Result<&'a [u8], ImageError> {
        let n = self.varint()?;
        self.take(usize::try_from(n).map_err(|_| ImageError::Truncated { at: self.at })?)
    }

    fn string(&mut self, field: u64) -> Result<&'a str, ImageError> {
        std::str::from_utf8(self.len_delimited()?).map_err(|_| ImageError::Utf8 { field })
    }

    fn fixed32(&mut self) -> Result<u32, ImageError> {
        let bytes = self.take(4)?;
        Ok(u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]))
    }

    fn skip(&mut self, wire: u64) -> Result<(), ImageError> {
        match wire {
            VARINT => self.varint().map(drop),
            1 => self.take(8).map(drop),
            LEN => self.len_delimited().map(drop),
            FIXED32 => self.take(4).map(drop),
            _ => Err(ImageError::Truncated { at: self.at }),
        }
    }
}

/// `google.protobuf.FileDescriptorSet` of `foxglove/RawImage.proto` and its one dependency,
/// as MCAP's protobuf profile wants it in the schema record.
pub fn schema_descriptor() -> Vec<u8> {
    // descriptor.proto field numbers and enum values.
    const TYPE_INT64: u64 = 3;
    const TYPE_INT32: u64 = 5;
    const TYPE_FIXED32: u64 = 7;
    const TYPE_STRING: u64 = 9;
    const TYPE_MESSAGE: u64 = 11;
    const TYPE_BYTES: u64 = 12;
    const LABEL_OPTIONAL: u64 = 1;

    fn field(name: &str, number: u64, kind: u64, type_name: Option<&str>) -> Vec<u8> {
        let mut out = Vec::new();
        put_bytes(&mut out, 1, name.as_bytes());
        put_uint(&mut out, 3, number);
        put_uint(&mut out, 4, LABEL_OPTIONAL);
        put_uint(&mut out, 5, kind);
        if let Some(type_name) = type_name {
            put_bytes(&mut out, 6, type_name.as_bytes());
        }
        out
    }
    fn message(name: &str, fields: &[Vec<u8>]) -> Vec<u8> {
        let mut out = Vec::new();
        put_bytes(&mut out, 1, name.as_bytes());
        for f in fields {
            put_bytes(&mut out, 2, f);
        }
        out
    }
    fn file(name: &str, package: &str, dependencies: &[&str], message: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        put_bytes(&mut out, 1, name.as_bytes());
        put_bytes(&mut out, 2, package.as_bytes());
        for d in dependencies {
            put_bytes(&mut out, 3, d.as_bytes());
        }
        put_bytes(&mut out, 4, message);
        put_bytes(&mut out, 12, b"proto3");
        out
    }

    let timestamp = file(
        "google/protobuf/timestamp.proto",
        "google.protobuf",
        &[],
        &message(
            "Timestamp",
            &[
                field("seconds", 1, TYPE_INT64, None),
                field("nanos", 2, TYPE_INT32, None),
            ],
        ),
    );
    let raw_image = file(
        "foxglove/RawImage.proto",
        "foxglove",
        &["google/protobuf/timestamp.proto"],
        &message(
            "RawImage",
            &[
                field(
                    "timestamp",
                    1,
                    TYPE_MESSAGE,
                    Some(".google.protobuf.Timestamp"),
                ),
                field("frame_id", 7, TYPE_STRING, None),
                field("width", 2, TYPE_FIXED32, None),
                field("height", 3, TYPE_FIXED32, None),
                field("encoding", 4, TYPE_STRING, None),
                field("step", 5, TYPE_FIXED32, None),
                field("data", 6, TYPE_BYTES, None),
            ],
        ),
    );
    let mut set = Vec::new();
    put_bytes(&mut set, 1, &timestamp);
    put_bytes(&mut set, 1, &raw_image);
    set
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn images_round_trip() {
        let pixels: Vec<u8> = (0..12u8).collect();
        for timestamp_ns in [0, 1_765_000_000_123_456_789, -1_500_000_000] {
            let image = RawImage {
                timestamp_ns,
                frame_id: "left",
                width: 4,
                height: 3,
                encoding: MONO8,
                step: 4,
                data: &pixels,
            };
            let bytes = image.encode();
            assert_eq!(RawImage::decode(&bytes), Ok(image));
        }
    }

    #[test]
    fn damaged_images_are_refused() {
        let pixels = [7u8; 12];
        let image = RawImage {
            timestamp_ns: 5,
            frame_id: "right",
            width: 4,
            height: 3,
            encoding: MONO8,
            step: 4,
            data: &pixels,
        };
        let bytes = image.encode();
        for cut in 1..bytes.len() {
            assert!(RawImage::decode(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        let mut wrong = bytes.clone();
        // field 2 (width) as a varint instead of fixed32
        let at = wrong.iter().position(|b| *b == (2 << 3 | 5)).unwrap();
        wrong[at] = 2 << 3;
        assert!(RawImage::decode(&wrong).is_err());
    }

    #[test]
    fn the_descriptor_names_both_files() {
        let set = schema_descriptor();
        let text = String::from_utf8_lossy(&set);
        for needle in [
            "foxglove/RawImage.proto",
            "google/protobuf/timestamp.proto",
            ".google.protobuf.Timestamp",
            "RawImage",
            "proto3",
        ] {
            assert!(text.contains(needle), "{needle}");
        }
    }
}
