#!/usr/bin/env python3
"""Python subscriber of the `depth` topic: proves the shared-memory contract is usable from
another language.

A ctypes mirror of `shared_types::DepthFrame` (layout pinned in
`shared_types/tests/layout.rs`) is used as the payload type of an iceoryx2 subscriber; each
received frame is checked against the pattern the Rust test
(`libs/transport/tests/python_interop.rs`) writes.

Exit status: 0 when `--count` frames were received intact and in order, 1 on a mismatch or
timeout, 2 when the `iceoryx2` package is missing.
"""

import argparse
import ctypes
import gc
import math
import sys
import time
from array import array

try:
    import iceoryx2 as iox2
except ImportError as e:  # pragma: no cover - reported by the Rust test
    print(
        f"cannot import the python iceoryx2 module ({e}): pip install iceoryx2==0.10.0",
        file=sys.stderr,
    )
    sys.exit(2)

MAX_DEPTH_WIDTH = 1280
MAX_DEPTH_HEIGHT = 720
MAX_DEPTH_PIXELS = MAX_DEPTH_WIDTH * MAX_DEPTH_HEIGHT


class FrameId(ctypes.Structure):
    """`shared_types::FrameId`: 32 bytes of NUL-padded UTF-8."""

    _fields_ = [("bytes", ctypes.c_uint8 * 32)]

    @staticmethod
    def type_name() -> str:
        return "rescue_grasp/FrameId/v1"

    def as_str(self) -> str:
        raw = bytes(self.bytes).split(b"\0", 1)[0]
        return raw.decode("utf-8", errors="replace")


class Header(ctypes.Structure):
    """`shared_types::Header`."""

    _fields_ = [
        ("sequence", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("frame_id", FrameId),
    ]

    @staticmethod
    def type_name() -> str:
        return "rescue_grasp/Header/v1"


class Pose(ctypes.Structure):
    """`shared_types::Pose`."""

    _fields_ = [
        ("translation_m", ctypes.c_double * 3),
        ("rotation_xyzw", ctypes.c_double * 4),
    ]

    @staticmethod
    def type_name() -> str:
        return "rescue_grasp/Pose/v1"


class CameraIntrinsics(ctypes.Structure):
    """`shared_types::CameraIntrinsics`."""

    _fields_ = [
        ("fx", ctypes.c_double),
        ("fy", ctypes.c_double),
        ("cx", ctypes.c_double),
        ("cy", ctypes.c_double),
    ]

    @staticmethod
    def type_name() -> str:
        return "rescue_grasp/CameraIntrinsics/v1"


class DepthFrame(ctypes.Structure):
    """`shared_types::DepthFrame` (`rescue_grasp/DepthFrame/v1`)."""

    _fields_ = [
        ("header", Header),
        ("world_from_camera", Pose),
        ("intrinsics", CameraIntrinsics),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("depth_scale_m", ctypes.c_float),
        ("reserved", ctypes.c_uint32),
        ("pixels", ctypes.c_uint16 * MAX_DEPTH_PIXELS),
    ]

    @staticmethod
    def type_name() -> str:
        # iceoryx2 compares this with the Rust `#[type_name]` when opening the service.
        return "rescue_grasp/DepthFrame/v1"


# (type, size, alignment, {field: offset}) exactly as pinned in shared_types/tests/layout.rs.
LAYOUT = [
    (FrameId, 32, 1, {"bytes": 0}),
    (Header, 48, 8, {"sequence": 0, "stamp_ns": 8, "frame_id": 16}),
    (Pose, 56, 8, {"translation_m": 0, "rotation_xyzw": 24}),
    (CameraIntrinsics, 32, 8, {"fx": 0, "fy": 8, "cx": 16, "cy": 24}),
    (
        DepthFrame,
        1_843_352,
        8,
        {
            "header": 0,
            "world_from_camera": 48,
            "intrinsics": 104,
            "width": 136,
            "height": 140,
            "depth_scale_m": 144,
            "reserved": 148,
            "pixels": 152,
        },
    ),
]


def check_layout() -> list:
    errors = []
    for ty, size, align, offsets in LAYOUT:
        if ctypes.sizeof(ty) != size:
            errors.append(f"sizeof({ty.__name__}): expected {size}, got {ctypes.sizeof(ty)}")
        if ctypes.alignment(ty) != align:
            errors.append(
                f"alignment({ty.__name__}): expected {align}, got {ctypes.alignment(ty)}"
            )
        declared = [f[0] for f in ty._fields_]
        if declared != list(offsets):
            errors.append(f"fields of {ty.__name__}: expected {list(offsets)}, got {declared}")
        for field, off in offsets.items():
            got = getattr(ty, field).offset if hasattr(ty, field) else None
            if got != off:
                errors.append(f"offset of {ty.__name__}.{field}: expected {off}, got {got}")
    return errors


WIDTH = 640
HEIGHT = 480
PIXELS = WIDTH * HEIGHT
STAMP_BASE = 1_700_000_000_000_000_000
# (i * 7) % 65521 for every pixel; the expected pixel i of frame `seq` is (base[i] + seq) % 65521.
_BASE = [(i * 7) % 65_521 for i in range(PIXELS)]


def expected_pixels(seq: int) -> bytes:
    s = seq % 65_521
    return array("H", [(b + s) % 65_521 for b in _BASE]).tobytes()


def close(a: float, b: float, rel: float = 1e-12) -> bool:
    return math.isclose(a, b, rel_tol=rel, abs_tol=1e-12)


def check_frame(f: DepthFrame) -> list:
    """Returns the mismatches of one frame as 'field: expected X, got Y' lines."""
    errors = []
    seq = f.header.sequence

    def expect(name, exp, got, ok=None):
        if not (exp == got if ok is None else ok):
            errors.append(f"{name}: expected {exp!r}, got {got!r}")

    expect("width", WIDTH, f.width)
    expect("height", HEIGHT, f.height)
    expect(
        "depth_scale_m",
        0.001,
        f.depth_scale_m,
        math.isclose(f.depth_scale_m, 0.001, rel_tol=1e-6),
    )
    for name, exp in (("fx", 615.0), ("fy", 615.5), ("cx", 320.25), ("cy", 240.75)):
        got = getattr(f.intrinsics, name)
        expect(f"intrinsics.{name}", exp, got, close(exp, got))
    expect("header.frame_id", "camera_optical", f.header.frame_id.as_str())
    expect("header.stamp_ns", STAMP_BASE + seq, f.header.stamp_ns)
    t_exp = [0.1, -0.2, 0.3 + seq]
    t_got = list(f.world_from_camera.translation_m)
    expect(
        "world_from_camera.translation_m",
        t_exp,
        t_got,
        all(close(e, g) for e, g in zip(t_exp, t_got)),
    )
    r_exp = [0.0, 0.0, 0.0, 1.0]
    r_got = list(f.world_from_camera.rotation_xyzw)
    expect("world_from_camera.rotation_xyzw", r_exp, r_got, r_exp == r_got)
    if f.width == WIDTH and f.height == HEIGHT:
        # Reads the pixels straight out of shared memory, one copy, compared as bytes.
        got = ctypes.string_at(ctypes.addressof(f.pixels), PIXELS * 2)
        exp = expected_pixels(seq)
        if got != exp:
            g = array("H", got)
            e = array("H", exp)
            bad = [i for i in range(PIXELS) if g[i] != e[i]]
            errors.append(
                f"pixels[{bad[0]}]: expected {e[bad[0]]}, got {g[bad[0]]} "
                f"({len(bad)} of {PIXELS} pixels differ)"
            )
    return errors


def run(args) -> int:
    config = iox2.config.default()
    # `global_cfg` is a live view of the config: assigning its prefix changes `config`.
    config.global_cfg.prefix = iox2.FileName.new(args.iox_prefix)
    node = (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new("python-subscriber"))
        .config(config)
        .create(iox2.ServiceType.Ipc)
    )
    service_name = iox2.ServiceName.new(args.service)
    # `open` checks the payload type (name, size, alignment) against the Rust side; QoS
    # settings that are not set here are taken from the existing service.
    service = node.service_builder(service_name).publish_subscribe(DepthFrame).open()
    event = node.service_builder(service_name).event().open()
    subscriber = service.subscriber_builder().create()
    listener = event.listener_builder().create()

    sequences = []
    failures = []
    deadline = time.monotonic() + args.timeout_s
    try:
        while len(sequences) < args.count and not failures:
            if time.monotonic() > deadline:
                failures.append(
                    f"timed out after {args.timeout_s} s with {len(sequences)} of "
                    f"{args.count} frames"
                )
                break
            # Woken by the Rust publisher's notifier; the timeout only bounds the wait.
            listener.timed_wait(iox2.Duration.from_millis(100))
            while len(sequences) < args.count:
                sample = subscriber.receive()
                if sample is None:
                    break
                try:
                    frame = sample.payload().contents
                    seq = frame.header.sequence
                    errs = check_frame(frame)
                    del frame
                finally:
                    sample.delete()
                if sequences and seq <= sequences[-1]:
                    errs.append(
                        f"header.sequence: expected > {sequences[-1]}, got {seq}"
                    )
                sequences.append(seq)
                if errs:
                    failures.extend(f"frame {seq}: {e}" for e in errs)
                    break
    finally:
        listener.delete()
        subscriber.delete()
        del listener, subscriber, event, service, node
        gc.collect()

    if failures:
        for line in failures:
            print(f"MISMATCH {line}", file=sys.stderr)
        print(f"received sequences: {sequences}", file=sys.stderr)
        return 1
    print(
        f"ok: {len(sequences)} DepthFrames intact, sequences {sequences[0]}..{sequences[-1]} "
        f"strictly increasing ({sequences})"
    )
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--service", required=True, help="iceoryx2 service name of the topic")
    parser.add_argument("--iox-prefix", required=True, help="iceoryx2 file prefix")
    parser.add_argument("--count", type=int, default=10, help="frames to receive")
    parser.add_argument("--timeout-s", type=float, default=30.0, help="overall limit")
    args = parser.parse_args()

    errors = check_layout()
    if errors:
        for e in errors:
            print(f"LAYOUT {e}", file=sys.stderr)
        return 1
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
