"""Reads an eyegate recording with the standard `mcap` package (PyPI) and its protobuf
decoder, as any other tool would: JSON channels by their JSON Schema, frames as
foxglove.CompressedImage (PNG, decoded here from the PNG specification with zlib alone) or
foxglove.RawImage. Prints a JSON summary for the test that runs it."""

import hashlib
import json
import struct
import sys
import zlib


def png_grey8(data):
    """Width, height and pixels of an 8-bit grey, non-interlaced PNG (ISO 15948)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    at, idat, header = 8, b"", None
    while at < len(data):
        (length,) = struct.unpack(">I", data[at:at + 4])
        kind, body = data[at + 4:at + 8], data[at + 8:at + 8 + length]
        (crc,) = struct.unpack(">I", data[at + 8 + length:at + 12 + length])
        assert zlib.crc32(kind + body) == crc, f"bad CRC in {kind}"
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        at += 12 + length
    width, height, depth, colour, _, _, interlace = header
    assert (depth, colour, interlace) == (8, 0, 0), header
    raw = zlib.decompress(idat)
    pixels = bytearray(width * height)
    previous = bytearray(width)
    for y in range(height):
        line = raw[y * (width + 1):(y + 1) * (width + 1)]
        kind, row = line[0], bytearray(line[1:])
        for x in range(width):
            a = row[x - 1] if x else 0
            b = previous[x]
            c = previous[x - 1] if x else 0
            if kind == 1:
                row[x] = (row[x] + a) & 255
            elif kind == 2:
                row[x] = (row[x] + b) & 255
            elif kind == 3:
                row[x] = (row[x] + (a + b) // 2) & 255
            elif kind == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                near = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                row[x] = (row[x] + near) & 255
            else:
                assert kind == 0, f"filter {kind}"
        pixels[y * width:(y + 1) * width] = row
        previous = row
    return width, height, bytes(pixels)

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(path):
    counts = {}
    schemas = {}
    image = None
    protobuf = DecoderFactory()
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            schemas[channel.topic] = schema.name
            if channel.message_encoding == "json":
                assert schema.encoding == "jsonschema", schema.encoding
                json.loads(schema.data)
                json.loads(message.data)
            elif channel.message_encoding == "protobuf":
                decoded = protobuf.decoder_for("protobuf", schema)(message.data)
                if image is None and channel.topic.endswith("/crop"):
                    if schema.name == "foxglove.CompressedImage":
                        width, height, pixels = png_grey8(decoded.data)
                        encoding = decoded.format
                    else:
                        width, height, pixels = decoded.width, decoded.height, decoded.data
                        encoding = decoded.encoding
                    image = {
                        "topic": channel.topic,
                        "width": width,
                        "height": height,
                        "encoding": encoding,
                        "bytes": len(pixels),
                        "sha256": hashlib.sha256(pixels).hexdigest(),
                        "frame_id": decoded.frame_id,
                    }
            else:
                raise SystemExit(f"unknown encoding {channel.message_encoding}")
        attachments = [a.name for a in reader.iter_attachments()]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    print(json.dumps({
        "counts": counts,
        "schemas": schemas,
        "image": image,
        "attachments": attachments,
        "metadata": metadata,
    }))


if __name__ == "__main__":
    main(sys.argv[1])
