#!/usr/bin/env python3
"""Reads a rescue-grasp recording with independent tools and checks it.

- the `mcap` package (PyPI) with CRC validation reads every record;
- raw channels (message encoding `rescue_grasp.raw`) are decoded using ONLY the layout JSON
  in their schema (no rescue-grasp code), and the decoded header is checked against the MCAP
  message record (sequence, publish time);
- Foxglove channels are decoded with `foxglove-schemas-protobuf`, and depth images are
  compared pixel for pixel with the raw channel.

Usage: check_recording.py FILE [--expect TOPIC=COUNT ...] [--require-foxglove]
Prints a JSON summary as its last line; exits 1 on any mismatch.
"""

import argparse
import json
import struct
import sys

from mcap.reader import make_reader

SCALARS = {"u8": "B", "u16": "H", "u32": "I", "u64": "Q", "i32": "i", "f32": "f", "f64": "d"}


def field(layout, name):
    for f in layout["fields"]:
        if f["name"] == name:
            return f
    raise KeyError(f"{layout['type_name']} has no field {name}")


def read_scalar(data, base, layout, path):
    """Reads the scalar at a dotted path like 'header.sequence' using the layout only."""
    offset = base
    current = layout
    parts = path.split(".")
    for i, p in enumerate(parts):
        f = field(current, p)
        offset += f["offset"]
        t = f["type"]
        if i + 1 < len(parts):
            assert t["kind"] == "struct", f"{p} is not a struct"
            current = t["layout"]
        else:
            assert t["kind"] == "scalar", f"{p} is not a scalar"
            fmt = "<" + SCALARS[t["scalar"]]
            if offset + struct.calcsize(fmt) > len(data):
                return 0  # beyond the recorded prefix: reads as zero
            return struct.unpack_from(fmt, data, offset)[0]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("file")
    ap.add_argument("--expect", action="append", default=[])
    ap.add_argument("--require-foxglove", action="store_true")
    args = ap.parse_args()
    errors = []
    counts = {}
    raw_decoded = 0
    fox_decoded = 0
    depth_by_time = {}
    images = []
    with open(args.file, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None:
            errors.append("no summary section (file not finished)")
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.message_encoding == "rescue_grasp.raw":
                assert schema.encoding == "rescue_grasp.layout+json", schema.encoding
                layout = json.loads(schema.data)
                data = message.data
                seq = read_scalar(data, 0, layout, "header.sequence")
                stamp = read_scalar(data, 0, layout, "header.stamp_ns")
                if seq % (1 << 32) != message.sequence:
                    errors.append(f"{channel.topic}: header.sequence {seq} != MCAP sequence {message.sequence}")
                if stamp != message.publish_time:
                    errors.append(f"{channel.topic}: header.stamp_ns {stamp} != publish_time {message.publish_time}")
                if len(data) > layout["size"]:
                    errors.append(f"{channel.topic}: {len(data)} bytes exceed the type size {layout['size']}")
                if layout["type_name"] == "rescue_grasp/DepthFrame/v1":
                    w = read_scalar(data, 0, layout, "width")
                    h = read_scalar(data, 0, layout, "height")
                    off = field(layout, "pixels")["offset"]
                    if len(data) != off + 2 * w * h:
                        errors.append(f"{channel.topic}: {len(data)} bytes for a {w}x{h} frame")
                    depth_by_time[message.publish_time] = bytes(data[off:off + 2 * w * h])
                raw_decoded += 1
            elif channel.message_encoding == "protobuf":
                from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
                from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
                from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
                from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
                kinds = {"foxglove.RawImage": RawImage, "foxglove.FrameTransform": FrameTransform,
                         "foxglove.CameraCalibration": CameraCalibration, "foxglove.FrameTransforms": FrameTransforms}
                cls = kinds.get(schema.name)
                if cls is None:
                    errors.append(f"{channel.topic}: unexpected schema {schema.name}")
                    continue
                m = cls()
                m.ParseFromString(message.data)
                if schema.name == "foxglove.RawImage":
                    if m.step != 2 * m.width or len(m.data) != m.step * m.height or m.encoding != "16UC1":
                        errors.append(f"{channel.topic}: inconsistent RawImage {m.width}x{m.height} step {m.step} {m.encoding}")
                    if "/depth" in channel.topic:
                        images.append((m.timestamp.seconds * 1_000_000_000 + m.timestamp.nanos, bytes(m.data)))
                transforms = [m] if schema.name == "foxglove.FrameTransform" else list(getattr(m, "transforms", []))
                if schema.name == "foxglove.FrameTransforms" and len(transforms) < 2:
                    errors.append(f"{channel.topic}: only {len(transforms)} link transforms")
                for tf in transforms:
                    q = tf.rotation
                    n = q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w
                    if abs(n - 1.0) > 1e-6 or not tf.child_frame_id or not tf.parent_frame_id:
                        errors.append(f"{channel.topic}: bad transform {tf}")
                fox_decoded += 1
    for t, img in images:
        raw = depth_by_time.get(t)
        if raw is None:
            errors.append(f"depth image at {t} has no raw frame")
        elif raw != img:
            errors.append(f"depth image at {t} differs from its raw frame")
    for e in args.expect:
        topic, n = e.rsplit("=", 1)
        if counts.get(topic, 0) != int(n):
            errors.append(f"{topic}: {counts.get(topic, 0)} messages, expected {n}")
    if args.require_foxglove and fox_decoded == 0:
        errors.append("no Foxglove message decoded")
    for e in errors[:20]:
        print("ERROR:", e, file=sys.stderr)
    print(json.dumps({"per_topic_counts": counts, "raw_decoded": raw_decoded, "foxglove_decoded": fox_decoded,
                      "images_compared": len(images), "errors": len(errors)}))
    sys.exit(1 if errors else 0)


if __name__ == "__main__":
    main()
