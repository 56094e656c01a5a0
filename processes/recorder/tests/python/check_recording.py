#!/usr/bin/env python3
"""Reads a rescue-grasp recording with independent tools and checks it.

- the `mcap` package (PyPI) with CRC validation reads every record;
- raw channels (message encoding `rescue_grasp.raw`) are decoded using ONLY the layout JSON
  in their schema (no rescue-grasp code), and the decoded header is checked against the MCAP
  message record (sequence, publish time);
- Foxglove channels are decoded with `foxglove-schemas-protobuf`, and depth images are
  compared pixel for pixel with the raw channel;
- map point clouds (`foxglove.PointCloud`): stride and fields as documented, one colour per
  label, grey for none; with --check-map, the last cloud of each map topic holds exactly the
  surface voxels (observed, |tsdf| <= half a voxel) of the map accumulated here from the raw
  `VoxelBlockBatch` messages, decoded with the layout only;
- scene updates (`foxglove.SceneUpdate`): every one deletes all entities first; a `scene`
  derived from a `SegmentTable` / `GraspCandidates` has one entity per valid entry of the raw
  message with the same publish time, a segment's box has the colour its label has in the
  cloud.

Usage: check_recording.py FILE [--expect TOPIC=COUNT ...] [--require-foxglove] [--check-map]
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


def struct_format(layout):
    """The struct format of a layout made only of scalars, checked to cover it exactly."""
    fmt = "<"
    at = 0
    for f in sorted(layout["fields"], key=lambda f: f["offset"]):
        t = f["type"]
        assert t["kind"] == "scalar" and f["offset"] == at, f"{layout['type_name']}: {f['name']} not packed"
        fmt += SCALARS[t["scalar"]]
        at += f["size"]
    assert struct.calcsize(fmt) == layout["size"], layout["type_name"]
    return fmt, [f["name"] for f in sorted(layout["fields"], key=lambda f: f["offset"])]


def array_of_structs(layout, name):
    """(offset, element size, element layout, length) of an array-of-struct field."""
    f = field(layout, name)
    t = f["type"]
    assert t["kind"] == "array" and t["element"]["kind"] == "struct", name
    return f["offset"], f["size"] // t["len"], t["element"]["layout"], t["len"]


def map_blocks(data, layout):
    """{block index: number of surface voxels} of a raw VoxelBlockBatch, from its layout."""
    vs = read_scalar(data, 0, layout, "voxel_size_m")
    n = read_scalar(data, 0, layout, "block_count")
    off, size, block_layout, cap = array_of_structs(layout, "blocks")
    idx = field(block_layout, "block_index")
    assert idx["type"]["kind"] == "array" and idx["type"]["element"]["scalar"] == "i32"
    voff, vsize, voxel_layout, vlen = array_of_structs(block_layout, "voxels")
    fmt, names = struct_format(voxel_layout)
    out = {}
    for b in range(min(n, cap)):
        base = off + b * size
        key = struct.unpack_from("<3i", data, base + idx["offset"])
        count = 0
        for values in struct.iter_unpack(fmt, data[base + voff:base + voff + vsize * vlen]):
            v = dict(zip(names, values))
            if v["weight"] > 0 and abs(v["tsdf_m"]) <= 0.5 * vs:
                count += 1
        out[key] = count
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("file")
    ap.add_argument("--expect", action="append", default=[])
    ap.add_argument("--require-foxglove", action="store_true")
    ap.add_argument("--check-map", action="store_true")
    args = ap.parse_args()
    errors = []
    counts = {}
    raw_decoded = 0
    fox_decoded = 0
    depth_by_time = {}
    images = []
    maps = {}  # raw map topic -> {block index: surface voxels}
    raw_counts = {}  # (raw topic, publish time) -> valid entries of a SegmentTable / GraspCandidates
    clouds = {}  # topic -> [point count]
    last_cloud = {}  # topic -> point count of the last cloud
    label_rgba = {}  # label -> (r, g, b, a) in the clouds
    box_rgba = {}  # segment id -> (r, g, b) of its box, 0..255
    scene_entities = {}  # topic -> [entity count]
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
                if layout["type_name"] == "rescue_grasp/VoxelBlockBatch/v1":
                    maps.setdefault(channel.topic, {}).update(map_blocks(bytes(data), layout))
                if layout["type_name"] == "rescue_grasp/SegmentTable/v1":
                    raw_counts[(channel.topic, message.publish_time)] = read_scalar(data, 0, layout, "segment_count")
                if layout["type_name"] == "rescue_grasp/GraspCandidates/v1":
                    raw_counts[(channel.topic, message.publish_time)] = read_scalar(data, 0, layout, "candidate_count")
                raw_decoded += 1
            elif channel.message_encoding == "protobuf":
                from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
                from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
                from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
                from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
                from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
                from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
                from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
                from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
                kinds = {"foxglove.RawImage": RawImage, "foxglove.FrameTransform": FrameTransform,
                         "foxglove.CameraCalibration": CameraCalibration, "foxglove.FrameTransforms": FrameTransforms,
                         "foxglove.PointCloud": PointCloud, "foxglove.SceneUpdate": SceneUpdate}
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
                if schema.name == "foxglove.PointCloud":
                    fields = [(f.name, f.offset, f.type) for f in m.fields]
                    f32, u32, u8 = PackedElementField.FLOAT32, PackedElementField.UINT32, PackedElementField.UINT8
                    want = [("x", 0, f32), ("y", 4, f32), ("z", 8, f32), ("label", 12, u32),
                            ("red", 16, u8), ("green", 17, u8), ("blue", 18, u8), ("alpha", 19, u8)]
                    if fields != want or m.point_stride != 20 or len(m.data) % 20 or not m.frame_id:
                        errors.append(f"{channel.topic}: unexpected cloud layout {fields} stride {m.point_stride} frame {m.frame_id!r}")
                    else:
                        n = len(m.data) // 20
                        for x, y, z, label, r, g, b, a in struct.iter_unpack("<fffI4B", m.data):
                            rgba = (r, g, b, a)
                            if label_rgba.setdefault(label, rgba) != rgba:
                                errors.append(f"{channel.topic}: label {label} in two colours")
                                break
                        clouds.setdefault(channel.topic, []).append(n)
                        last_cloud[channel.topic] = n
                if schema.name == "foxglove.SceneUpdate":
                    if not m.deletions or m.deletions[0].type != SceneEntityDeletion.ALL:
                        errors.append(f"{channel.topic}: a scene update that does not delete all first")
                    scene_entities.setdefault(channel.topic, []).append(len(m.entities))
                    source = channel.metadata.get("derived_from", "")
                    expected = raw_counts.get((source, message.publish_time))
                    if channel.topic.endswith("/scene") and expected is not None and expected != len(m.entities):
                        errors.append(f"{channel.topic}: {len(m.entities)} entities for {expected} entries of {source}")
                    for e in m.entities:
                        if not e.frame_id or not (e.cubes or e.lines or e.texts):
                            errors.append(f"{channel.topic}: empty entity {e.id!r}")
                        if e.id.startswith("segment/"):
                            if len(e.cubes) != 1 or len(e.texts) != 1 or not 0 < e.cubes[0].color.a < 1:
                                errors.append(f"{channel.topic}: segment entity {e.id} is not one translucent box and a text")
                            c = e.cubes[0].color
                            box_rgba[int(e.id.split("/")[1])] = tuple(round(v * 255) for v in (c.r, c.g, c.b))
                        if e.lines and any(len(l.points) != 8 for l in e.lines):
                            errors.append(f"{channel.topic}: gripper glyph {e.id} without its 8 points")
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
    if label_rgba.get(0, (128, 128, 128, 255)) != (128, 128, 128, 255):
        errors.append(f"unlabelled points are not grey: {label_rgba[0]}")
    for sid, rgb in box_rgba.items():
        if sid in label_rgba and label_rgba[sid][:3] != rgb:
            errors.append(f"segment {sid}: box colour {rgb} differs from its points' {label_rgba[sid][:3]}")
    map_points = {}
    for topic, blocks in maps.items():
        map_points[topic] = sum(blocks.values())
        if args.check_map and last_cloud.get(topic + "/points") != map_points[topic]:
            errors.append(f"{topic}/points: last cloud has {last_cloud.get(topic + '/points')} points, "
                          f"the map of the raw batches {map_points[topic]} surface voxels")
    for e in args.expect:
        topic, n = e.rsplit("=", 1)
        if counts.get(topic, 0) != int(n):
            errors.append(f"{topic}: {counts.get(topic, 0)} messages, expected {n}")
    if args.require_foxglove and fox_decoded == 0:
        errors.append("no Foxglove message decoded")
    for e in errors[:20]:
        print("ERROR:", e, file=sys.stderr)
    print(json.dumps({"per_topic_counts": counts, "raw_decoded": raw_decoded, "foxglove_decoded": fox_decoded,
                      "images_compared": len(images), "clouds": clouds, "map_points": map_points,
                      "scene_entities": scene_entities, "errors": len(errors)}))
    sys.exit(1 if errors else 0)


if __name__ == "__main__":
    main()
