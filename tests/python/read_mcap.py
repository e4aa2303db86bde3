"""Reads an eyegate recording with the standard `mcap` package (PyPI) and its protobuf
decoder, as any other tool would: JSON channels by their JSON Schema, frames as
foxglove.RawImage. Prints a JSON summary for the test that runs it."""

import json
import sys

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
                    image = {
                        "topic": channel.topic,
                        "width": decoded.width,
                        "height": decoded.height,
                        "encoding": decoded.encoding,
                        "bytes": len(decoded.data),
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
