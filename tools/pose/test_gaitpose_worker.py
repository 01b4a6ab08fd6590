# SPDX-License-Identifier: Apache-2.0 OR MIT
"""Tests of gaitpose_worker over its real stdin/stdout protocol.

    python -m unittest -v test_gaitpose_worker

Uses the example JPEGs in examples/ (frames of the synthetic rig).
"""

import json
import os
import struct
import subprocess
import sys
import unittest

import cv2
import numpy as np

import gaitpose_worker as gw
from gaitpose_client import PoseWorker

HERE = os.path.dirname(os.path.abspath(__file__))
EXAMPLE = os.path.join(HERE, "testdata", "cam0_000300.jpg")
# cam4 looks from behind-right: BlazePose keeps left/right apart there; in the
# side view (cam0) single frames can swap or merge the legs.
EXAMPLE_OBLIQUE = os.path.join(HERE, "testdata", "cam4_000300.jpg")


def jpeg(path=EXAMPLE):
    with open(path, "rb") as f:
        return f.read()


class WorkerTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.w = PoseWorker(stderr=subprocess.DEVNULL)

    @classmethod
    def tearDownClass(cls):
        cls.w.close()

    def test_handshake(self):
        info = self.w.info
        self.assertEqual(info["protocol"], gw.PROTOCOL_VERSION)
        self.assertEqual(info["landmarks"], 33)
        self.assertEqual(info["landmark_names"][27], "left_ankle")
        self.assertEqual(info["mediapipe"], "0.10.14")

    def test_ping_echoes_id(self):
        h, p = self.w.call({"op": "ping", "id": 12345678901234})
        self.assertTrue(h["ok"])
        self.assertEqual(h["id"], 12345678901234)
        self.assertEqual(p, b"")

    def test_person_found_in_pixels(self):
        h, p = self.w.pose("found", jpeg(), static=True)
        self.assertTrue(h["ok"], h)
        self.assertTrue(h["found"])
        self.assertEqual((h["width"], h["height"]), (1920, 1080))
        lm = np.array(h["landmarks"])
        wl = np.array(h["world_landmarks"])
        self.assertEqual(lm.shape, (33, 5))
        self.assertEqual(wl.shape, (33, 5))
        # the actor stands in the middle third of the frame, feet low
        self.assertTrue(600 < lm[:, 0].mean() < 1300)
        self.assertGreater(lm[27:33, 1].min(), 750)
        self.assertTrue(((lm[:, 3:] >= 0) & (lm[:, 3:] <= 1)).all())
        self.assertGreater(lm[23:33, 4].mean(), 0.9)  # presence is kept
        # world landmarks: metres around the hips; legs about 0.8 m long
        self.assertLess(np.abs(wl[23:25, :3].mean(axis=0)).max(), 0.05)
        self.assertTrue(0.6 < np.linalg.norm(wl[23, :3] - wl[27, :3]) < 1.0)
        self.assertIsNone(h["mask"])
        self.assertEqual(p, b"")

    def test_mask_u8_and_png(self):
        h, p = self.w.pose("mask", jpeg(), static=True, segmentation=True, mask_downscale=4)
        self.assertTrue(h["ok"], h)
        m = h["mask"]
        self.assertEqual((m["format"], m["width"], m["height"]), ("u8", 480, 270))
        self.assertEqual(len(p), m["length"])
        a = np.frombuffer(p, np.uint8).reshape(270, 480)
        self.assertTrue(0.005 < (a >= 128).mean() < 0.2)
        h, p = self.w.pose("mask", jpeg(), static=True, segmentation=True, mask_format="png")
        self.assertTrue(h["ok"], h)
        img = cv2.imdecode(np.frombuffer(p, np.uint8), cv2.IMREAD_UNCHANGED)
        self.assertEqual(img.shape, (1080, 1920))

    def test_raw_formats_match_jpeg(self):
        bgr = cv2.imread(EXAMPLE)
        ref, _ = self.w.pose("r-jpeg", jpeg(), static=True)
        for fmt, arr in (("bgr8", bgr), ("rgb8", bgr[:, :, ::-1])):
            h, _ = self.w.pose("r-" + fmt, np.ascontiguousarray(arr).tobytes(), fmt=fmt,
                               width=1920, height=1080, static=True)
            self.assertTrue(h["ok"] and h["found"], h)
            self.assertLess(np.abs(np.array(h["landmarks"]) - np.array(ref["landmarks"])).max(), 1e-2)
        grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        h, _ = self.w.pose("r-grey", grey.tobytes(), fmt="gray8", width=1920, height=1080, static=True)
        self.assertTrue(h["ok"] and h["found"], h)

    def test_reduced_decode_keeps_full_size_pixels(self):
        ref, _ = self.w.pose("red-1", jpeg(EXAMPLE_OBLIQUE), static=True)
        h, _ = self.w.pose("red-2", jpeg(EXAMPLE_OBLIQUE), static=True, decode_reduce=2)
        self.assertEqual((h["width"], h["height"]), (1920, 1080))
        a = np.array(h["landmarks"])[23:33, :2]
        b = np.array(ref["landmarks"])[23:33, :2]
        swapped = b.reshape(5, 2, 2)[:, ::-1].reshape(10, 2)  # left <-> right
        # compare either labelling: left/right decisions are fragile
        d = min(np.median(np.linalg.norm(a - b, axis=1)),
                np.median(np.linalg.norm(a - swapped, axis=1)))
        self.assertLess(d, 8.0)

    def test_streams_are_independent_and_resettable(self):
        a, _ = self.w.pose("s-a", jpeg())
        b, _ = self.w.pose("s-b", jpeg(EXAMPLE_OBLIQUE))
        self.assertTrue(a["tracker_reset"] and b["tracker_reset"])
        a2, _ = self.w.pose("s-a", jpeg())
        self.assertFalse(a2["tracker_reset"])
        h, _ = self.w.call({"op": "reset", "stream": "s-a"})
        self.assertEqual(h["dropped"], ["s-a"])
        a3, _ = self.w.pose("s-a", jpeg())
        self.assertTrue(a3["tracker_reset"])
        # changing a graph option rebuilds the tracker
        a4, _ = self.w.pose("s-a", jpeg(), segmentation=True)
        self.assertTrue(a4["tracker_reset"])

    def test_prepare_makes_the_tracker(self):
        h, _ = self.w.call({"op": "prepare", "stream": "p", "options": {"segmentation": True}})
        self.assertTrue(h["ok"] and h["tracker_reset"], h)
        h, _ = self.w.pose("p", jpeg(), segmentation=True)
        self.assertFalse(h["tracker_reset"])

    def test_timestamps_must_increase(self):
        h, _ = self.w.pose("ts", jpeg(), timestamp_us=1_000_000)
        self.assertTrue(h["ok"])
        h, _ = self.w.pose("ts", jpeg(), timestamp_us=1_000_000)
        self.assertFalse(h["ok"])
        self.assertIn("timestamp", h["error"])
        h, _ = self.w.pose("ts", jpeg(), timestamp_us=1_016_667)
        self.assertTrue(h["ok"])

    def test_request_errors_are_responses(self):
        bad = [
            ({"op": "pose", "stream": "e"}, b"\xff\xd8garbage"),
            ({"op": "pose", "stream": "e"}, b""),
            ({"op": "pose", "stream": "e", "options": {"decode_reduce": 2}}, b"\x00\x01"),
            ({"op": "pose", "stream": "e", "format": "rgb8", "width": 10, "height": 10}, b"abc"),
            ({"op": "pose", "stream": "e", "format": "yuv"}, b"abc"),
            ({"op": "pose", "stream": "e", "options": {"nope": True}}, jpeg()),
            ({"op": "pose", "stream": "e", "options": {"static": "yes"}}, jpeg()),
            ({"op": "pose", "stream": "e", "options": {"mask_downscale": 0}}, jpeg()),
            ({"op": "pose"}, jpeg()),
            ({"op": "frobnicate"}, b""),
        ]
        for header, payload in bad:
            h, p = self.w.call(dict(header, id="x"), payload)
            self.assertFalse(h["ok"], header)
            self.assertIsInstance(h["error"], str)
            self.assertEqual(h["id"], "x")
        h, _ = self.w.call({"op": "ping"})
        self.assertTrue(h["ok"])

    def test_truncated_jpeg_does_not_crash(self):
        data = jpeg()
        h, _ = self.w.pose("trunc", data[: len(data) // 3], static=True)
        self.assertIn("ok", h)  # libjpeg may return a partial image or fail
        h, _ = self.w.call({"op": "ping"})
        self.assertTrue(h["ok"])


class LifecycleTest(unittest.TestCase):
    def spawn(self):
        p = subprocess.Popen([sys.executable, os.path.join(HERE, "gaitpose_worker.py")],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             stderr=subprocess.DEVNULL)
        self.procs = getattr(self, "procs", []) + [p]
        line = p.stdout.readline()
        self.assertTrue(line.startswith(b"GAITPOSE 1 {"))
        json.loads(line.split(b" ", 2)[2])
        return p

    def tearDown(self):
        for p in getattr(self, "procs", []):
            p.stdout.close()

    def test_eof_exits_zero(self):
        p = self.spawn()
        p.stdin.close()
        self.assertEqual(p.wait(timeout=30), 0)

    def test_bad_magic_is_fatal_with_message(self):
        p = self.spawn()
        p.stdin.write(struct.pack("<4sII", b"NOPE", 2, 0) + b"{}")
        p.stdin.close()
        h, _ = gw.read_frame(p.stdout)
        self.assertFalse(h["ok"])
        self.assertIn("magic", h["error"])
        self.assertEqual(p.wait(timeout=30), 2)

    def test_missing_mediapipe_exits_3_with_the_install_hint(self):
        # The worker's own source run with mediapipe made unimportable.
        boot = ("import runpy, sys; sys.modules['mediapipe'] = None; sys.argv = ['gaitpose']; "
                f"runpy.run_path({os.path.join(HERE, 'gaitpose_worker.py')!r}, run_name='__main__')")
        p = subprocess.run([sys.executable, "-c", boot], stdin=subprocess.DEVNULL,
                           capture_output=True, timeout=60)
        self.assertEqual(p.returncode, gw.EXIT_NOT_INSTALLED)
        self.assertEqual(p.stdout, b"")  # no handshake
        err = p.stderr.decode()
        self.assertIn("gaitpose: cannot start BlazePose", err)
        self.assertIn("tools/install-pose", err)

    def test_truncated_frame_is_fatal(self):
        p = self.spawn()
        p.stdin.write(struct.pack("<4sII", b"GPF1", 50, 0) + b'{"op"')
        p.stdin.close()
        h, _ = gw.read_frame(p.stdout)
        self.assertIn("truncated", h["error"])
        self.assertEqual(p.wait(timeout=30), 2)


if __name__ == "__main__":
    unittest.main()
