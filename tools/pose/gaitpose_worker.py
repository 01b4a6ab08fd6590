#!/usr/bin/env python3
# SPDX-License-Identifier: Apache-2.0 OR MIT
"""gaitpose worker: a long-lived BlazePose (MediaPipe Pose, GHUM 33 landmarks) process.

The gaitrig stage starts this program once and drives it over stdin/stdout.
Each camera ("stream") gets its own MediaPipe pose graph, so tracking mode
(re-using the previous frame's landmarks as the next region of interest) works
per camera.

Only the models shipped inside the mediapipe==0.10.14 wheel are used
(pose_detection.tflite and pose_landmark_full.tflite, i.e. model_complexity=1);
nothing is ever downloaded.

Protocol, version 1
===================

All integers are little-endian.  stdout carries nothing but the protocol;
anything else the process (or native code in it) prints goes to stderr.

1. Handshake.  When ready, the worker writes ONE line of ASCII/UTF-8:

       GAITPOSE 1 {"worker": "gaitpose", "protocol": 1, ...}\\n

   i.e. the magic ``GAITPOSE``, a space, the protocol version as a decimal
   integer, a space, a JSON object (no newline inside) and ``\\n``.  A client
   must check the magic and the version and stop if it does not support it.
   The JSON lists the mediapipe version, the model, the landmark names and
   the limits below.  The client may write requests before the handshake
   arrives (they are simply buffered by the pipe).

2. Frames.  After the handshake, both directions carry frames:

       offset size  field
       0      4     magic  b"GPF1"
       4      4     u32 header_len   (1 .. 65536)
       8      4     u32 payload_len  (0 .. 268435456)
       12     H     header: UTF-8 JSON object
       12+H   P     payload: raw bytes (meaning given by the header)

   The worker answers every request with exactly one response frame, in
   request order.  A response echoes the request's ``id`` (any JSON value the
   client chose, e.g. a u64) and ``op``.

3. Requests (header ``op``):

   ``pose`` - payload is the image.
       stream        str   camera id; each stream has its own tracker (required)
       id            any   echoed back
       format        str   "jpeg" (default) | "rgb8" | "bgr8" | "gray8"
       width,height  int   required for raw formats (payload = H*W*channels bytes,
                           rows packed, no padding)
       timestamp_us  int   optional, capture time in microseconds; must increase
                           per stream.  Used by the landmark/segmentation
                           smoothing filters.  Default: previous + 33333.
       options       obj   optional, all keys optional:
         segmentation       bool  (false) return the person mask
         mask_format        str   "u8" (default, raw rows) | "png" (8-bit grey PNG)
         mask_downscale     int   (1) mask is resized by 1/N (area average) from
                                  the decoded image's size, so with
                                  decode_reduce R it is 1/(R*N) of the input
         static             bool  (false) run the detector on every image (no tracking)
         smooth_landmarks   bool  (true)  MediaPipe's temporal landmark filter
         smooth_segmentation bool (true)  MediaPipe's temporal mask filter
         min_detection_confidence float (0.5)
         min_tracking_confidence  float (0.5)
         decode_reduce      int   1 | 2 | 4 | 8 (1): decode JPEG at 1/N scale
                                  (libjpeg DCT scaling); ignored for raw images.
                                  Landmarks are still given in pixels of the
                                  full-size input image.
       The keys static, smooth_*, min_*_confidence and segmentation define the
       stream's graph; changing any of them rebuilds that stream's tracker
       (tracking state is lost; the response then has "tracker_reset": true).

   ``prepare``  - make (or rebuild) the tracker of ``stream`` for ``options``
                  now, without an image.  This moves only the graph set-up
                  (~10 ms); the first image of a stream is still slow
                  (~0.25 s) as TFLite/XNNPACK initialise lazily.
                  Response: ``tracker_reset``.
   ``reset``    - drop the tracker of ``stream`` (or of all streams if absent);
                  the response lists them in ``dropped``.
   ``ping``     - no-op; the response carries uptime_s, served, errors,
                  streams (names) and max_rss_kib.
   ``shutdown`` - the worker answers and exits with status 0.  EOF on stdin
                  also ends the worker (status 0).

4. Responses: a header JSON object with
       op, id              echoed
       ok                  bool; false means "error" holds a message and the
                           request had no other effect
       error               str (only when ok is false)
   and, for ``pose`` when ok:
       stream              echoed
       width, height       size of the input image (pixels)
       found               bool: a person was found
       landmarks           33 x [x_px, y_px, z, visibility, presence] or null.
                           x_px, y_px in pixels of the input image, OpenCV
                           convention (integer = centre of a pixel, so the
                           image spans -0.5 .. width-0.5); z is MediaPipe's
                           relative depth (origin at the hip midpoint, smaller
                           = nearer the camera) scaled by the image width, so
                           it is in pixel units like x.  Any number that
                           MediaPipe gives as non-finite is sent as null.
       world_landmarks     33 x [x, y, z, visibility, presence] in metres,
                           origin at the hip midpoint (MediaPipe's
                           pose_world_landmarks; y points down) or null
       mask                null, or {"format", "width", "height", "offset",
                           "length"}: the payload bytes [offset, offset+length)
                           hold the mask (u8: 0 = background .. 255 = person,
                           width*height bytes row-major; png: a PNG file)
       tracker_reset       bool: a new tracker was made for this request
       timing_ms           {"decode", "setup" (tracker creation), "inference",
                           "mask" (mask encoding + landmark packing), "total"}
   Errors in a request (bad JPEG, bad size, unknown op...) give ok=false and
   the worker goes on.  Only a broken frame stream (bad magic, oversize
   lengths, truncated frame, header that is not JSON) is fatal: the worker
   writes one error response (id null) and exits with status 2.

5. Start-up failure.  If mediapipe, OpenCV or a model file is missing, the
   worker writes no handshake: it prints one line beginning ``gaitpose:``
   to stderr (what is missing, and how to install it) and exits with
   status 3.

Landmark ids (BlazePose GHUM topology) are listed in LANDMARK_NAMES below.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import struct
import sys
import time
from typing import Any, BinaryIO, Optional

PROTOCOL_VERSION = 1
EXIT_PROTOCOL = 2
EXIT_NOT_INSTALLED = 3
INSTALL_HINT = ("Install it with tools/install-pose (a venv with mediapipe==0.10.14 and numpy<2 "
                "at /opt/gaitrig/pose-venv; no network is used at run time).")
HANDSHAKE_MAGIC = "GAITPOSE"
FRAME_MAGIC = b"GPF1"
FRAME_PREFIX = struct.Struct("<4sII")
MAX_HEADER = 64 * 1024
MAX_PAYLOAD = 256 * 1024 * 1024

LANDMARK_NAMES = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer",
    "right_eye_inner", "right_eye", "right_eye_outer", "left_ear", "right_ear",
    "mouth_left", "mouth_right", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
    "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle",
    "right_ankle", "left_heel", "right_heel", "left_foot_index",
    "right_foot_index",
)

_GRAPH = "mediapipe/modules/pose_landmark/pose_landmark_cpu.binarypb"
_MODELS = (
    "mediapipe/modules/pose_detection/pose_detection.tflite",
    "mediapipe/modules/pose_landmark/pose_landmark_full.tflite",
)
_DETECTOR_THRESHOLD = "posedetectioncpu__TensorsToDetectionsCalculator.min_score_thresh"
_TRACKING_THRESHOLD = (
    "poselandmarkbyroicpu__tensorstoposelandmarksandsegmentation__"
    "ThresholdingCalculator.threshold"
)
_DEFAULT_OPTIONS = {
    "segmentation": False,
    "mask_format": "u8",
    "mask_downscale": 1,
    "static": False,
    "smooth_landmarks": True,
    "smooth_segmentation": True,
    "min_detection_confidence": 0.5,
    "min_tracking_confidence": 0.5,
    "decode_reduce": 1,
}
_GRAPH_KEYS = (
    "segmentation", "static", "smooth_landmarks", "smooth_segmentation",
    "min_detection_confidence", "min_tracking_confidence",
)


class RequestError(Exception):
    """A request that cannot be served; reported to the client, not fatal."""


class ProtocolError(Exception):
    """The frame stream is broken; the worker cannot go on."""


# --------------------------------------------------------------------------
# framing


def read_exact(f: BinaryIO, n: int) -> Optional[bytes]:
    """Read exactly n bytes; None on EOF before the first byte."""
    buf = bytearray()
    while len(buf) < n:
        chunk = f.read(n - len(buf))
        if not chunk:
            if not buf:
                return None
            raise ProtocolError(f"truncated frame: wanted {n} bytes, got {len(buf)}")
        buf += chunk
    return bytes(buf)


def read_frame(f: BinaryIO) -> Optional[tuple[dict, bytes]]:
    """Read one frame; None on a clean EOF between frames."""
    prefix = read_exact(f, FRAME_PREFIX.size)
    if prefix is None:
        return None
    magic, hlen, plen = FRAME_PREFIX.unpack(prefix)
    if magic != FRAME_MAGIC:
        raise ProtocolError(f"bad frame magic {magic!r}")
    if not 0 < hlen <= MAX_HEADER:
        raise ProtocolError(f"header length {hlen} out of range")
    if plen > MAX_PAYLOAD:
        raise ProtocolError(f"payload length {plen} out of range")
    raw = read_exact(f, hlen)
    payload = read_exact(f, plen) if plen else b""
    if raw is None or payload is None:
        raise ProtocolError("truncated frame")
    try:
        header = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ProtocolError(f"header is not JSON: {e}") from None
    if not isinstance(header, dict):
        raise ProtocolError("header is not a JSON object")
    return header, payload


def encode_header(header: dict) -> bytes:
    raw = json.dumps(header, separators=(",", ":"), allow_nan=False).encode("utf-8")
    if len(raw) > MAX_HEADER:
        raise ValueError(f"header of {len(raw)} bytes exceeds {MAX_HEADER}")
    return raw


def write_frame(f: BinaryIO, header: dict, payload: bytes = b"", raw: Optional[bytes] = None) -> None:
    """Write one frame; raw is the already encoded header, if the caller has it."""
    if raw is None:
        raw = encode_header(header)
    f.write(FRAME_PREFIX.pack(FRAME_MAGIC, len(raw), len(payload)))
    f.write(raw)
    if payload:
        f.write(payload)
    f.flush()


# --------------------------------------------------------------------------
# mediapipe


def _package_root() -> str:
    import mediapipe

    return os.path.dirname(os.path.dirname(os.path.abspath(mediapipe.__file__)))


def check_models() -> list[str]:
    """Paths of the bundled models; raise if one is missing (we never download)."""
    root = _package_root()
    paths = [os.path.join(root, m) for m in _MODELS]
    missing = [p for p in paths if not os.path.isfile(p)]
    if missing:
        raise RuntimeError(f"model file(s) missing from the mediapipe package: {missing}")
    return paths


def _graph_config(threads: int):
    """The expanded PoseLandmarkCpu graph with thread counts pinned.

    The graph is taken from the wheel's binarypb, expanded by MediaPipe's
    validator, and parsed in binary form (options of calculators whose
    protos are not imported survive as unknown fields).  We set the default
    executor's pool size and the XNNPACK delegate's thread count of both
    TFLite inference nodes.
    """
    from mediapipe.calculators.tensor import inference_calculator_pb2
    from mediapipe.framework import calculator_pb2, thread_pool_executor_pb2
    from mediapipe.python._framework_bindings import resource_util, validated_graph_config

    root = _package_root()
    resource_util.set_resource_dir(root)
    validated = validated_graph_config.ValidatedGraphConfig()
    validated.initialize(binary_graph_path=os.path.join(root, _GRAPH))
    cfg = calculator_pb2.CalculatorGraphConfig.FromString(validated.binary_config)
    inference_ext = inference_calculator_pb2.InferenceCalculatorOptions.ext
    patched = 0
    for node in cfg.node:
        if node.calculator == "InferenceCalculatorCpu":
            node.options.Extensions[inference_ext].delegate.xnnpack.num_threads = threads
            patched += 1
    if patched != 2:
        raise RuntimeError(f"expected 2 inference nodes in the pose graph, found {patched}")
    del cfg.executor[:]
    executor = cfg.executor.add()
    executor.options.Extensions[
        thread_pool_executor_pb2.ThreadPoolExecutorOptions.ext
    ].num_threads = threads
    return cfg


class Tracker:
    """One MediaPipe pose graph (one camera), as mp.solutions.pose.Pose with
    model_complexity=1, but keeping 'presence', taking real timestamps and
    using a fixed number of threads."""

    def __init__(self, graph_config, opts: dict):
        from mediapipe.python import solution_base

        static = bool(opts["static"])
        self.key = tuple(opts[k] for k in _GRAPH_KEYS)
        self.segmentation = bool(opts["segmentation"])
        self.last_ts: Optional[int] = None
        self._solution = solution_base.SolutionBase(
            graph_config=graph_config,
            side_inputs={
                "model_complexity": 1,
                "smooth_landmarks": bool(opts["smooth_landmarks"]) and not static,
                "enable_segmentation": self.segmentation,
                "smooth_segmentation": bool(opts["smooth_segmentation"]) and not static,
                "use_prev_landmarks": not static,
            },
            calculator_params={
                _DETECTOR_THRESHOLD: float(opts["min_detection_confidence"]),
                _TRACKING_THRESHOLD: float(opts["min_tracking_confidence"]),
            },
            outputs=["pose_landmarks", "pose_world_landmarks", "segmentation_mask"],
        )

    def process(self, rgb, timestamp_us: Optional[int]):
        """Run the graph on an HxWx3 uint8 RGB array; returns the solution outputs."""
        if timestamp_us is None:
            timestamp_us = 33333 if self.last_ts is None else self.last_ts + 33333
        elif self.last_ts is not None and timestamp_us <= self.last_ts:
            raise RequestError(
                f"timestamp_us {timestamp_us} is not after the stream's previous {self.last_ts}"
            )
        # SolutionBase adds 33333 us to its clock before sending the packet.
        self._solution._simulated_timestamp = timestamp_us - 33333
        out = self._solution.process({"image": rgb})
        self.last_ts = timestamp_us
        return out

    def close(self) -> None:
        try:
            self._solution.close()
        except Exception:  # already closed or broken: nothing more to free
            pass


# --------------------------------------------------------------------------
# request handling


def _opt_bool(v: Any, name: str) -> bool:
    if not isinstance(v, bool):
        raise RequestError(f"option {name} must be a boolean")
    return v


def parse_options(raw: Any) -> dict:
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise RequestError("options must be an object")
    unknown = set(raw) - set(_DEFAULT_OPTIONS)
    if unknown:
        raise RequestError(f"unknown option(s): {sorted(unknown)}")
    o = dict(_DEFAULT_OPTIONS)
    o.update(raw)
    for k in ("segmentation", "static", "smooth_landmarks", "smooth_segmentation"):
        _opt_bool(o[k], k)
    if o["mask_format"] not in ("u8", "png"):
        raise RequestError("mask_format must be 'u8' or 'png'")
    md = o["mask_downscale"]
    if not isinstance(md, int) or isinstance(md, bool) or not 1 <= md <= 64:
        raise RequestError("mask_downscale must be an integer 1..64")
    if o["decode_reduce"] not in (1, 2, 4, 8) or isinstance(o["decode_reduce"], bool):
        raise RequestError("decode_reduce must be 1, 2, 4 or 8")
    for k in ("min_detection_confidence", "min_tracking_confidence"):
        v = o[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
            raise RequestError(f"{k} must be a number in [0, 1]")
        o[k] = float(v)
    return o


_JPEG_FLAGS = None


def decode_image(header: dict, payload: bytes, reduce: int):
    """Return (rgb HxWx3 uint8, input_width, input_height)."""
    import cv2
    import numpy as np

    global _JPEG_FLAGS
    if _JPEG_FLAGS is None:
        _JPEG_FLAGS = {
            1: cv2.IMREAD_COLOR,
            2: cv2.IMREAD_REDUCED_COLOR_2,
            4: cv2.IMREAD_REDUCED_COLOR_4,
            8: cv2.IMREAD_REDUCED_COLOR_8,
        }
    fmt = header.get("format", "jpeg")
    if fmt == "jpeg":
        if not payload:
            raise RequestError("empty image payload")
        buf = np.frombuffer(payload, np.uint8)
        if reduce == 1:
            bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
            if bgr is None:
                raise RequestError("JPEG decode failed")
            h, w = bgr.shape[:2]
        else:
            # The reduced decode rounds the size up; the full size comes from
            # the JPEG header so that pixel coordinates refer to it.
            w, h = jpeg_size(payload)
            bgr = cv2.imdecode(buf, _JPEG_FLAGS[reduce])
            if bgr is None:
                raise RequestError("JPEG decode failed")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), w, h
    channels = {"rgb8": 3, "bgr8": 3, "gray8": 1}.get(fmt)
    if channels is None:
        raise RequestError(f"unknown image format {fmt!r}")
    w, h = header.get("width"), header.get("height")
    if not all(isinstance(v, int) and not isinstance(v, bool) and 0 < v <= 65535 for v in (w, h)):
        raise RequestError("raw images need integer width and height in 1..65535")
    if len(payload) != w * h * channels:
        raise RequestError(
            f"payload is {len(payload)} bytes, {fmt} {w}x{h} needs {w * h * channels}"
        )
    img = np.frombuffer(payload, np.uint8).reshape(h, w, channels)
    if fmt == "rgb8":
        return np.ascontiguousarray(img), w, h
    if fmt == "bgr8":
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB), w, h
    return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB), w, h


def jpeg_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a JPEG's SOFn marker."""
    if data[:2] != b"\xff\xd8":
        raise RequestError("not a JPEG (no SOI marker)")
    i = 2
    n = len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            raise RequestError("corrupt JPEG marker stream")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01,) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        seg = struct.unpack(">H", data[i + 2 : i + 4])[0]
        if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF):
            if i + 9 > n:
                break
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            if w == 0 or h == 0:
                raise RequestError("JPEG with zero size")
            return w, h
        i += 2 + seg
    raise RequestError("JPEG size not found")


def _num(v: float, nd: int) -> Optional[float]:
    return round(v, nd) if math.isfinite(v) else None


def _landmarks(lms, sx: float, sy: float, sz: float, off: float, nd: int):
    """[[x*sx - off, y*sy - off, z*sz, visibility, presence], ...]; non-finite -> null."""
    return [
        [_num(lm.x * sx - off, nd), _num(lm.y * sy - off, nd), _num(lm.z * sz, nd),
         _num(lm.visibility, 5), _num(lm.presence, 5)]
        for lm in lms.landmark
    ]


def encode_mask(mask, downscale: int, fmt: str) -> tuple[dict, bytes]:
    import cv2
    import numpy as np

    m = np.clip(mask * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if downscale > 1:
        h, w = m.shape[:2]
        m = cv2.resize(
            m, (max(1, w // downscale), max(1, h // downscale)), interpolation=cv2.INTER_AREA
        )
    h, w = m.shape[:2]
    if fmt == "png":
        ok, enc = cv2.imencode(".png", m)
        if not ok:
            raise RequestError("PNG encode failed")
        data = enc.tobytes()
    else:
        data = np.ascontiguousarray(m).tobytes()
    return {"format": fmt, "width": w, "height": h, "offset": 0, "length": len(data)}, data


class Worker:
    def __init__(self, threads: int = 1, max_streams: int = 64):
        self.threads = threads
        self.max_streams = max_streams
        self.trackers: dict[str, Tracker] = {}
        self.graph_config = _graph_config(threads)
        self.started = time.monotonic()
        self.served = 0
        self.errors = 0

    def handshake(self) -> str:
        import mediapipe

        info = {
            "worker": "gaitpose",
            "protocol": PROTOCOL_VERSION,
            "mediapipe": mediapipe.__version__,
            "model": "blazepose_ghum_full",
            "model_complexity": 1,
            "landmarks": len(LANDMARK_NAMES),
            "landmark_names": list(LANDMARK_NAMES),
            "pixel_convention": "opencv",
            "image_formats": ["jpeg", "rgb8", "bgr8", "gray8"],
            "mask_formats": ["u8", "png"],
            "max_header": MAX_HEADER,
            "max_payload": MAX_PAYLOAD,
            "threads": self.threads,
            "pid": os.getpid(),
        }
        return f"{HANDSHAKE_MAGIC} {PROTOCOL_VERSION} {json.dumps(info, separators=(',', ':'))}\n"

    def handle(self, header: dict, payload: bytes) -> tuple[dict, bytes]:
        op = header.get("op")
        resp: dict = {"op": op, "id": header.get("id")}
        try:
            if op == "pose":
                body, data = self._pose(header, payload)
            elif op == "prepare":
                body, data = self._prepare(header), b""
            elif op == "reset":
                body, data = self._reset(header), b""
            elif op == "ping":
                body, data = self._stats(), b""
            elif op == "shutdown":
                body, data = {}, b""
            else:
                raise RequestError(f"unknown op {op!r}")
        except RequestError as e:
            self.errors += 1
            resp.update(ok=False, error=str(e))
            return resp, b""
        except Exception as e:  # mediapipe/OpenCV failure: report, keep serving
            self.errors += 1
            resp.update(ok=False, error=f"{type(e).__name__}: {e}")
            return resp, b""
        self.served += 1
        resp["ok"] = True
        resp.update(body)
        return resp, data

    def _stats(self) -> dict:
        return {
            "uptime_s": round(time.monotonic() - self.started, 3),
            "served": self.served,
            "errors": self.errors,
            "streams": sorted(self.trackers),
            "max_rss_kib": _max_rss_kib(),
        }

    def _reset(self, header: dict) -> dict:
        stream = header.get("stream")
        if stream is None:
            names = list(self.trackers)
        else:
            names = [stream] if stream in self.trackers else []
        for n in names:
            self.trackers.pop(n).close()
        return {"stream": stream, "dropped": names}

    def _prepare(self, header: dict) -> dict:
        stream = header.get("stream")
        if not isinstance(stream, str) or not stream:
            raise RequestError("prepare needs a non-empty string 'stream'")
        _, fresh = self._tracker(stream, parse_options(header.get("options")))
        return {"stream": stream, "tracker_reset": fresh}

    def _tracker(self, stream: str, opts: dict) -> tuple[Tracker, bool]:
        key = tuple(opts[k] for k in _GRAPH_KEYS)
        tr = self.trackers.get(stream)
        if tr is not None and tr.key == key:
            return tr, False
        if tr is not None:
            self.trackers.pop(stream).close()
        elif len(self.trackers) >= self.max_streams:
            raise RequestError(f"too many streams (max {self.max_streams}); reset some")
        tr = Tracker(self.graph_config, opts)
        self.trackers[stream] = tr
        return tr, True

    def _pose(self, header: dict, payload: bytes) -> tuple[dict, bytes]:
        t0 = time.perf_counter()
        stream = header.get("stream")
        if not isinstance(stream, str) or not stream:
            raise RequestError("pose needs a non-empty string 'stream'")
        opts = parse_options(header.get("options"))
        ts = header.get("timestamp_us")
        if ts is not None and (isinstance(ts, bool) or not isinstance(ts, int) or ts <= 0):
            raise RequestError("timestamp_us must be a positive integer")
        rgb, width, height = decode_image(header, payload, opts["decode_reduce"])
        t1 = time.perf_counter()
        tracker, fresh = self._tracker(stream, opts)
        t1b = time.perf_counter()
        try:
            out = tracker.process(rgb, ts)
        except RequestError:
            raise
        except Exception:
            # A failed graph may be in any state: start the stream afresh next time.
            self.trackers.pop(stream, None)
            tracker.close()
            raise
        t2 = time.perf_counter()
        found = out.pose_landmarks is not None
        body: dict = {
            "stream": stream,
            "width": width,
            "height": height,
            "found": found,
            "landmarks": None,
            "world_landmarks": None,
            "mask": None,
            "tracker_reset": fresh,
        }
        if found:
            body["landmarks"] = _landmarks(out.pose_landmarks, width, height, width, 0.5, 3)
            body["world_landmarks"] = _landmarks(out.pose_world_landmarks, 1.0, 1.0, 1.0, 0.0, 5)
        data = b""
        if opts["segmentation"] and out.segmentation_mask is not None:
            body["mask"], data = encode_mask(
                out.segmentation_mask, opts["mask_downscale"], opts["mask_format"]
            )
        t3 = time.perf_counter()
        body["timing_ms"] = {
            "decode": round((t1 - t0) * 1e3, 3),
            "setup": round((t1b - t1) * 1e3, 3),
            "inference": round((t2 - t1b) * 1e3, 3),
            "mask": round((t3 - t2) * 1e3, 3),
            "total": round((t3 - t0) * 1e3, 3),
        }
        return body, data

    def close(self) -> None:
        for tr in self.trackers.values():
            tr.close()
        self.trackers.clear()


def _max_rss_kib() -> int:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


# --------------------------------------------------------------------------
# main


def _claim_stdout() -> BinaryIO:
    """Keep the real stdout for the protocol and point fd 1 at stderr, so that
    stray prints (Python or native) cannot corrupt the frame stream."""
    sys.stdout.flush()
    proto_fd = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    return os.fdopen(proto_fd, "wb", buffering=1 << 16)


def serve(threads: int, max_streams: int) -> int:
    out = _claim_stdout()
    inp = os.fdopen(os.dup(0), "rb", buffering=1 << 16)
    os.environ.setdefault("GLOG_minloglevel", "2")
    # mediapipe's audio tasks import sounddevice, whose library lookup runs
    # ldconfig and gcc at import time; mediapipe copes with its absence.
    sys.modules.setdefault("sounddevice", None)
    import warnings

    # protobuf 4.25 warns about an API mediapipe 0.10.14 still uses.
    warnings.filterwarnings("ignore", message=r"SymbolDatabase\.GetPrototype")
    try:
        import cv2

        cv2.setNumThreads(threads)
        check_models()
        worker = Worker(threads=threads, max_streams=max_streams)
    except (ImportError, RuntimeError, OSError) as e:
        print(f"gaitpose: cannot start BlazePose in {sys.executable}: {type(e).__name__}: {e}. "
              f"{INSTALL_HINT}", file=sys.stderr)
        return EXIT_NOT_INSTALLED
    out.write(worker.handshake().encode("utf-8"))
    out.flush()
    status = 0
    try:
        while True:
            try:
                frame = read_frame(inp)
            except ProtocolError as e:
                write_frame(out, {"op": None, "id": None, "ok": False, "error": f"protocol: {e}"})
                status = EXIT_PROTOCOL
                break
            if frame is None:
                break
            header, payload = frame
            resp, data = worker.handle(header, payload)
            try:
                raw = encode_header(resp)
            except (TypeError, ValueError) as e:  # e.g. a non-finite number
                resp = {"op": resp.get("op"), "id": resp.get("id"), "ok": False,
                        "error": f"response not encodable: {e}"}
                raw, data = encode_header(resp), b""
            write_frame(out, resp, data, raw=raw)
            if header.get("op") == "shutdown":
                break
    except BrokenPipeError:
        status = 0  # the client went away; nothing left to tell it
    finally:
        worker.close()
    return status


def selftest(images: list[str]) -> int:
    """Start a worker subprocess and exercise the protocol; exit status 0 = pass."""
    import subprocess

    import numpy as np

    proc = subprocess.Popen(
        [sys.executable, os.path.abspath(__file__)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
    )
    failures = 0

    def check(cond: bool, what: str) -> None:
        nonlocal failures
        print(("ok   " if cond else "FAIL ") + what, file=sys.stderr)
        failures += 0 if cond else 1

    def call(header: dict, payload: bytes = b""):
        write_frame(proc.stdin, header, payload)
        r = read_frame(proc.stdout)
        assert r is not None, "worker closed stdout"
        return r

    line = proc.stdout.readline().decode()
    magic, version, info = line.split(" ", 2)
    check(magic == HANDSHAKE_MAGIC and int(version) == PROTOCOL_VERSION, "handshake")
    check(json.loads(info)["landmarks"] == 33, "handshake lists 33 landmarks")
    h, _ = call({"op": "ping", "id": 1})
    check(h["ok"] and h["id"] == 1, "ping")
    h, _ = call({"op": "pose", "id": 2, "stream": "t", "format": "jpeg"}, b"not a jpeg")
    check(not h["ok"] and "JPEG" in h["error"], "bad JPEG gives an error response")
    h, _ = call({"op": "pose", "id": 3, "stream": "t", "format": "rgb8", "width": 4, "height": 4}, b"x")
    check(not h["ok"], "raw image of the wrong size gives an error response")
    blank = np.full((240, 320, 3), 128, np.uint8)
    h, _ = call(
        {"op": "pose", "id": 4, "stream": "t", "format": "rgb8", "width": 320, "height": 240,
         "options": {"segmentation": True}},
        blank.tobytes(),
    )
    check(h["ok"] and h["found"] is False and h["landmarks"] is None, "blank image: no person")
    h, _ = call({"op": "pose", "id": 5, "stream": "t", "options": {"bogus": 1}}, b"")
    check(not h["ok"] and "bogus" in h["error"], "unknown option rejected")
    for k, path in enumerate(images):
        with open(path, "rb") as f:
            data = f.read()
        h, m = call(
            {"op": "pose", "id": 100 + k, "stream": f"img{k}",
             "options": {"segmentation": True, "static": True, "mask_downscale": 4}},
            data,
        )
        ok = h["ok"] and h["found"] and len(h["landmarks"]) == 33 and len(h["world_landmarks"]) == 33
        ok = ok and h["mask"] is not None and len(m) == h["mask"]["width"] * h["mask"]["height"]
        check(ok, f"{path}: person found, 33+33 landmarks, mask "
                  f"({h.get('timing_ms', {}).get('total')} ms)")
    h, _ = call({"op": "reset", "id": 6})
    check(h["ok"] and "t" in h["dropped"], "reset drops all streams")
    h, _ = call({"op": "shutdown", "id": 7})
    check(h["ok"], "shutdown acknowledged")
    proc.stdin.close()
    rc = proc.wait(timeout=30)
    check(rc == 0, "worker exits 0")
    print(f"selftest: {'PASS' if failures == 0 else f'{failures} FAILED'}", file=sys.stderr)
    return 0 if failures == 0 else 1


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--threads", type=int, default=1,
                   help="threads for MediaPipe's executor, XNNPACK and OpenCV (default 1)")
    p.add_argument("--max-streams", type=int, default=64, help="most trackers kept at once")
    p.add_argument("--selftest", nargs="*", metavar="IMAGE",
                   help="run the protocol self-test (optionally on JPEG files with a person)")
    a = p.parse_args(argv)
    if a.threads < 1:
        p.error("--threads must be >= 1")
    if a.selftest is not None:
        return selftest(a.selftest)
    return serve(a.threads, a.max_streams)


if __name__ == "__main__":
    sys.exit(main())
