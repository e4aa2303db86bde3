//! Frames as Foxglove's image messages (protobuf), the schemas generic MCAP viewers show:
//! `foxglove.CompressedImage` holding a lossless PNG (what the recorder writes), or
//! `foxglove.RawImage` (Mono8, what recordings before PNG hold, and `--images raw`).
//!
//! The schemas are the ones Foxglove publishes; their `FileDescriptorSet`s and the messages
//! are encoded here by hand (a few fields), which spares the recording a protobuf toolchain.

use std::borrow::Cow;

/// Schema name, encodings and image encoding of the raw frame channels.
pub const SCHEMA_NAME: &str = "foxglove.RawImage";
pub const SCHEMA_ENCODING: &str = "protobuf";
pub const MESSAGE_ENCODING: &str = "protobuf";
pub const MONO8: &str = "mono8";
/// Schema name and format of the PNG frame channels.
pub const COMPRESSED_SCHEMA_NAME: &str = "foxglove.CompressedImage";
pub const PNG: &str = "png";

/// A decoded PNG may hold at most this many bytes of pixels: a recording is not trusted to
/// say how much memory its images need (the largest sensor here is 1280x1024).
const MAX_PIXELS: usize = 64 << 20;

/// How frame pixels are stored: PNG (lossless; the rig's crops take 57 % of their bytes,
/// zstd alone 81 %: BENCHMARKS.md) or raw Mono8 (chunk compression only).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ImageCodec {
    #[default]
    Png,
    Raw,
}

impl std::str::FromStr for ImageCodec {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        match text {
            "png" => Ok(ImageCodec::Png),
            "raw" => Ok(ImageCodec::Raw),
            other => Err(format!(
                "unknown image codec {other:?}; expected png or raw"
            )),
        }
    }
}

impl ImageCodec {
    pub fn schema_name(self) -> &'static str {
        match self {
            ImageCodec::Png => COMPRESSED_SCHEMA_NAME,
            ImageCodec::Raw => SCHEMA_NAME,
        }
    }

    /// The schema record's data: the message's `FileDescriptorSet`.
    pub fn schema_descriptor(self) -> Vec<u8> {
        match self {
            ImageCodec::Png => compressed_schema_descriptor(),
            ImageCodec::Raw => schema_descriptor(),
        }
    }

    /// One Mono8 image (`width` x `height`, rows packed) as this codec's message.
    pub fn encode(
        self,
        timestamp_ns: i64,
        frame_id: &str,
        width: u32,
        height: u32,
        pixels: &[u8],
    ) -> Vec<u8> {
        match self {
            ImageCodec::Raw => RawImage {
                timestamp_ns,
                frame_id,
                width,
                height,
                encoding: MONO8,
                step: width,
                data: pixels,
            }
            .encode(),
            ImageCodec::Png => CompressedImage {
                timestamp_ns,
                frame_id,
                format: PNG,
                data: &png_encode(width, height, pixels),
            }
            .encode(),
        }
    }
}

/// A recorded image's pixels, whichever message holds them.
#[derive(Clone, Debug, PartialEq)]
pub struct Pixels<'a> {
    pub timestamp_ns: i64,
    pub frame_id: &'a str,
    pub width: u32,
    pub height: u32,
    /// Bytes from one row to the next.
    pub step: u32,
    pub data: Cow<'a, [u8]>,
}

impl Pixels<'_> {
    /// Decodes a `foxglove.RawImage` (Mono8) or a `foxglove.CompressedImage` (PNG, 8-bit
    /// grey). The two are told apart by their field 3's wire type (RawImage's height is a
    /// fixed32, CompressedImage's format a string), so a reader needs no schema.
    pub fn decode(bytes: &[u8]) -> Result<Pixels<'_>, ImageError> {
        if first_wire_type_of(bytes, 3)? == Some(LEN) {
            let image = CompressedImage::decode(bytes)?;
            if image.format != PNG {
                return Err(ImageError::Format(image.format.to_owned()));
            }
            let (width, height, data) = png_decode(image.data)?;
            return Ok(Pixels {
                timestamp_ns: image.timestamp_ns,
                frame_id: image.frame_id,
                width,
                height,
                step: width,
                data: Cow::Owned(data),
            });
        }
        let image = RawImage::decode(bytes)?;
        if image.encoding != MONO8 {
            return Err(ImageError::Format(image.encoding.to_owned()));
        }
        Ok(Pixels {
            timestamp_ns: image.timestamp_ns,
            frame_id: image.frame_id,
            width: image.width,
            height: image.height,
            step: image.step,
            data: Cow::Borrowed(image.data),
        })
    }
}

/// The wire type of the first occurrence of `field` at the message's top level.
fn first_wire_type_of(bytes: &[u8], field: u64) -> Result<Option<u64>, ImageError> {
    let mut reader = Reader { bytes, at: 0 };
    while !reader.done() {
        let tag = reader.varint()?;
        if tag >> 3 == field {
            return Ok(Some(tag & 7));
        }
        reader.skip(tag & 7)?;
    }
    Ok(None)
}

/// PNG of an 8-bit grey image: fdeflate's fast mode with the average filter, the best of
/// PNG's fast settings on sensor noise (BENCHMARKS.md, "Recording budget").
fn png_encode(width: u32, height: u32, pixels: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(pixels.len() * 3 / 5 + 1024);
    let mut encoder = png::Encoder::new(&mut out, width, height);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Fast);
    encoder.set_filter(png::Filter::Avg);
    // Writing to memory fails only on a size the PNG cannot hold (the caller's mistake, the
    // window never exceeds the frame).
    let written = encoder
        .write_header()
        .and_then(|mut writer| writer.write_image_data(pixels));
    debug_assert!(written.is_ok(), "PNG of {width}x{height}: {written:?}");
    out
}

fn png_decode(data: &[u8]) -> Result<(u32, u32, Vec<u8>), ImageError> {
    let png_error = |e: png::DecodingError| ImageError::Png(e.to_string());
    let decoder = png::Decoder::new_with_limits(
        std::io::Cursor::new(data),
        png::Limits { bytes: MAX_PIXELS },
    );
    let mut reader = decoder.read_info().map_err(png_error)?;
    let info = reader.info();
    let (width, height) = (info.width, info.height);
    if info.color_type != png::ColorType::Grayscale || info.bit_depth != png::BitDepth::Eight {
        return Err(ImageError::Format(format!(
            "png {:?} {:?}",
            info.color_type, info.bit_depth
        )));
    }
    let bytes = width as usize * height as usize;
    if bytes > MAX_PIXELS {
        return Err(ImageError::TooLarge { width, height });
    }
    let mut pixels = vec![0; bytes];
    reader.next_frame(&mut pixels).map_err(png_error)?;
    Ok((width, height, pixels))
}

/// One `foxglove.CompressedImage`, borrowed.
#[derive(Clone, Debug, PartialEq)]
pub struct CompressedImage<'a> {
    pub timestamp_ns: i64,
    pub frame_id: &'a str,
    pub format: &'a str,
    pub data: &'a [u8],
}

impl CompressedImage<'_> {
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.data.len() + 64);
        put_bytes(&mut out, 1, &timestamp(self.timestamp_ns));
        put_bytes(&mut out, 4, self.frame_id.as_bytes());
        put_bytes(&mut out, 3, self.format.as_bytes());
        // Data last, as in RawImage.
        put_bytes(&mut out, 2, self.data);
        out
    }

    pub fn decode(bytes: &[u8]) -> Result<CompressedImage<'_>, ImageError> {
        let mut image = CompressedImage {
            timestamp_ns: 0,
            frame_id: "",
            format: "",
            data: &[],
        };
        let mut reader = Reader { bytes, at: 0 };
        while !reader.done() {
            let tag = reader.varint()?;
            let (field, wire) = (tag >> 3, tag & 7);
            match (field, wire) {
                (1, LEN) => image.timestamp_ns = read_timestamp(reader.len_delimited()?)?,
                (2, LEN) => image.data = reader.len_delimited()?,
                (3, LEN) => image.format = reader.string(field)?,
                (4, LEN) => image.frame_id = reader.string(field)?,
                (1..=4, wire) => {
                    return Err(ImageError::WireType {
                        field,
                        wire,
                        expected: LEN,
                    });
                }
                (_, wire) => reader.skip(wire)?,
            }
        }
        if image.data.is_empty() {
            return Err(ImageError::Truncated { at: bytes.len() });
        }
        Ok(image)
    }
}

fn timestamp(timestamp_ns: i64) -> Vec<u8> {
    let mut stamp = Vec::new();
    let seconds = timestamp_ns.div_euclid(1_000_000_000);
    let nanos = timestamp_ns.rem_euclid(1_000_000_000);
    // int64 / int32 varints: two's complement, so a negative second is ten bytes.
    put_uint(&mut stamp, 1, seconds as u64);
    put_uint(&mut stamp, 2, nanos as u64);
    stamp
}

fn read_timestamp(bytes: &[u8]) -> Result<i64, ImageError> {
    let mut inner = Reader { bytes, at: 0 };
    let (mut seconds, mut nanos) = (0i64, 0i64);
    while !inner.done() {
        let tag = inner.varint()?;
        match (tag >> 3, tag & 7) {
            (1, VARINT) => seconds = inner.varint()? as i64,
            (2, VARINT) => nanos = i64::from(inner.varint()? as i32),
            (_, wire) => inner.skip(wire)?,
        }
    }
    Ok(seconds * 1_000_000_000 + nanos)
}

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
    #[error("image: truncated at byte {at}")]
    Truncated { at: usize },
    #[error("image: field {field} has wire type {wire}, expected {expected}")]
    WireType {
        field: u64,
        wire: u64,
        expected: u64,
    },
    #[error("image: field {field} is not UTF-8")]
    Utf8 { field: u64 },
    #[error("image: not Mono8 or 8-bit grey PNG but {0:?}")]
    Format(String),
    #[error("image: {width}x{height} is larger than any sensor's")]
    TooLarge { width: u32, height: u32 },
    #[error("image: PNG: {0}")]
    Png(String),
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
        put_bytes(&mut out, 1, &timestamp(self.timestamp_ns));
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
                (1, LEN) => image.timestamp_ns = read_timestamp(reader.len_delimited()?)?,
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

// descriptor.proto field numbers and enum values.
const TYPE_INT64: u64 = 3;
const TYPE_INT32: u64 = 5;
const TYPE_FIXED32: u64 = 7;
const TYPE_STRING: u64 = 9;
const TYPE_MESSAGE: u64 = 11;
const TYPE_BYTES: u64 = 12;
const LABEL_OPTIONAL: u64 = 1;

fn descriptor_field(name: &str, number: u64, kind: u64, type_name: Option<&str>) -> Vec<u8> {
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

fn descriptor_message(name: &str, fields: &[Vec<u8>]) -> Vec<u8> {
    let mut out = Vec::new();
    put_bytes(&mut out, 1, name.as_bytes());
    for f in fields {
        put_bytes(&mut out, 2, f);
    }
    out
}

fn descriptor_file(name: &str, package: &str, dependencies: &[&str], message: &[u8]) -> Vec<u8> {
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

/// A `FileDescriptorSet` of one `foxglove/<message>.proto` and its one dependency,
/// `google/protobuf/timestamp.proto`, as MCAP's protobuf profile wants it in the schema
/// record.
fn foxglove_descriptor(message: &str, fields: &[Vec<u8>]) -> Vec<u8> {
    let timestamp = descriptor_file(
        "google/protobuf/timestamp.proto",
        "google.protobuf",
        &[],
        &descriptor_message(
            "Timestamp",
            &[
                descriptor_field("seconds", 1, TYPE_INT64, None),
                descriptor_field("nanos", 2, TYPE_INT32, None),
            ],
        ),
    );
    let file = descriptor_file(
        &format!("foxglove/{message}.proto"),
        "foxglove",
        &["google/protobuf/timestamp.proto"],
        &descriptor_message(message, fields),
    );
    let mut set = Vec::new();
    put_bytes(&mut set, 1, &timestamp);
    put_bytes(&mut set, 1, &file);
    set
}

fn timestamp_field() -> Vec<u8> {
    descriptor_field(
        "timestamp",
        1,
        TYPE_MESSAGE,
        Some(".google.protobuf.Timestamp"),
    )
}

/// The schema of `foxglove.RawImage`.
pub fn schema_descriptor() -> Vec<u8> {
    foxglove_descriptor(
        "RawImage",
        &[
            timestamp_field(),
            descriptor_field("frame_id", 7, TYPE_STRING, None),
            descriptor_field("width", 2, TYPE_FIXED32, None),
            descriptor_field("height", 3, TYPE_FIXED32, None),
            descriptor_field("encoding", 4, TYPE_STRING, None),
            descriptor_field("step", 5, TYPE_FIXED32, None),
            descriptor_field("data", 6, TYPE_BYTES, None),
        ],
    )
}

/// The schema of `foxglove.CompressedImage`.
pub fn compressed_schema_descriptor() -> Vec<u8> {
    foxglove_descriptor(
        "CompressedImage",
        &[
            timestamp_field(),
            descriptor_field("frame_id", 4, TYPE_STRING, None),
            descriptor_field("data", 2, TYPE_BYTES, None),
            descriptor_field("format", 3, TYPE_STRING, None),
        ],
    )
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

    /// A rig-like picture: a gradient, a dark disc and noise from a fixed sequence.
    fn picture(width: u32, height: u32) -> Vec<u8> {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        (0..height)
            .flat_map(|y| (0..width).map(move |x| (x, y)))
            .map(|(x, y)| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let (dx, dy) = (f64::from(x) - 40.0, f64::from(y) - 30.0);
                let base = if dx * dx + dy * dy < 200.0 {
                    20.0
                } else {
                    100.0 + f64::from(x)
                };
                (base + (state % 9) as f64 - 4.0).clamp(0.0, 255.0) as u8
            })
            .collect()
    }

    #[test]
    fn png_images_decode_to_the_same_pixels() {
        let (width, height) = (97, 61);
        let pixels = picture(width, height);
        for codec in [ImageCodec::Png, ImageCodec::Raw] {
            let bytes = codec.encode(-1_500_000_001, "left", width, height, &pixels);
            let image = Pixels::decode(&bytes).unwrap();
            assert_eq!(
                (
                    image.timestamp_ns,
                    image.frame_id,
                    image.width,
                    image.height
                ),
                (-1_500_000_001, "left", width, height),
                "{codec:?}"
            );
            assert_eq!(image.data.as_ref(), pixels.as_slice(), "{codec:?}");
        }
        let png = ImageCodec::Png.encode(0, "left", width, height, &pixels);
        assert!(
            png.len() < pixels.len(),
            "{} of {}",
            png.len(),
            pixels.len()
        );
    }

    fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = !0u32;
        for byte in bytes {
            crc ^= u32::from(*byte);
            for _ in 0..8 {
                crc = if crc & 1 == 1 {
                    (crc >> 1) ^ 0xedb8_8320
                } else {
                    crc >> 1
                };
            }
        }
        !crc
    }

    #[test]
    fn damaged_png_images_are_refused() {
        let pixels = picture(40, 30);
        let bytes = ImageCodec::Png.encode(5, "right", 40, 30, &pixels);
        for cut in 1..bytes.len() {
            assert!(Pixels::decode(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        let image = CompressedImage::decode(&bytes).unwrap();
        let jpeg = CompressedImage {
            format: "jpeg",
            ..image.clone()
        };
        assert!(matches!(
            Pixels::decode(&jpeg.encode()),
            Err(ImageError::Format(_))
        ));
        let mut flipped = image.data.to_vec();
        let middle = flipped.len() / 2;
        flipped[middle] ^= 0x40;
        let damaged = CompressedImage {
            data: &flipped,
            ..image
        };
        assert!(Pixels::decode(&damaged.encode()).is_err());
        // A PNG that claims more pixels than any sensor is refused before it is allocated.
        let huge = ImageCodec::Png.encode(0, "left", 1, 1, &[0]);
        let mut huge = CompressedImage::decode(&huge).unwrap().data.to_vec();
        huge[16..24].copy_from_slice(&[0, 0, 0x40, 0, 0, 0, 0x40, 0]);
        let crc = crc32(&huge[12..29]);
        huge[29..33].copy_from_slice(&crc.to_be_bytes());
        assert!(
            matches!(png_decode(&huge), Err(ImageError::TooLarge { .. })),
            "{:?}",
            png_decode(&huge)
        );
    }

    #[test]
    fn the_descriptors_name_their_files() {
        let set = compressed_schema_descriptor();
        let text = String::from_utf8_lossy(&set);
        for needle in [
            "foxglove/CompressedImage.proto",
            "CompressedImage",
            "format",
        ] {
            assert!(text.contains(needle), "{needle}");
        }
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
