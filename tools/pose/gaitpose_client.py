# SPDX-License-Identifier: Apache-2.0 OR MIT
"""Minimal Python client for gaitpose_worker (protocol 1).

Reference for the Rust client: start the worker, read the handshake line,
then write request frames and read one response frame per request.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Optional, Sequence

import gaitpose_worker as gw

HERE = os.path.dirname(os.path.abspath(__file__))


class PoseWorker:
    def __init__(self, argv: Optional[Sequence[str]] = None, prefix: Sequence[str] = (),
                 stderr=None, env=None):
        """prefix: e.g. ["taskset", "-c", "0", "nice", "-n", "10"]."""
        cmd = list(prefix) + [sys.executable, os.path.join(HERE, "gaitpose_worker.py")]
        cmd += list(argv or [])
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=stderr, env=env)
        line = self.proc.stdout.readline().decode("utf-8")
        parts = line.rstrip("\n").split(" ", 2)
        if len(parts) != 3 or parts[0] != gw.HANDSHAKE_MAGIC:
            raise RuntimeError(f"bad handshake {line!r}")
        if int(parts[1]) != gw.PROTOCOL_VERSION:
            raise RuntimeError(f"unsupported protocol version {parts[1]}")
        self.info = json.loads(parts[2])
        self._next_id = 0

    def call(self, header: dict, payload: bytes = b"") -> tuple[dict, bytes]:
        if "id" not in header:
            self._next_id += 1
            header = dict(header, id=self._next_id)
        gw.write_frame(self.proc.stdin, header, payload)
        r = gw.read_frame(self.proc.stdout)
        if r is None:
            raise RuntimeError("worker closed its output")
        return r

    def pose(self, stream: str, image: bytes, fmt: str = "jpeg", width: int = None,
             height: int = None, timestamp_us: int = None, **options) -> tuple[dict, bytes]:
        h = {"op": "pose", "stream": stream, "format": fmt}
        if width is not None:
            h["width"], h["height"] = width, height
        if timestamp_us is not None:
            h["timestamp_us"] = timestamp_us
        if options:
            h["options"] = options
        return self.call(h, image)

    def close(self) -> int:
        if self.proc.poll() is None:
            try:
                self.call({"op": "shutdown"})
            except (BrokenPipeError, RuntimeError):
                pass
            self.proc.stdin.close()
        rc = self.proc.wait(timeout=30)
        self.proc.stdout.close()
        return rc

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
