# SPDX-License-Identifier: Apache-2.0 OR MIT
"""The baseline of `bench_pose`: mediapipe's own Python API in a plain loop.

    bench_plain.py LIST OUT.json [static]

LIST is a text file, one image per line: ``camera<TAB>path``. Every JPEG is
read into memory first; then, in the file's order, each is decoded with
cv2.imdecode, converted to RGB and given to that camera's own
``mp.solutions.pose.Pose(model_complexity=1)`` (tracking mode, mediapipe's
defaults otherwise). The first image of each camera is a warm-up (mediapipe
initialises lazily) and is not timed. OUT gets the wall and CPU seconds of
the timed loop (CPU: this whole process, every thread) and the image
landmarks, to compare with the worker's. With ``static``, every image is
analysed on its own (``static_image_mode=True``, one Pose for all images;
the first image is the warm-up), as the view sweep does.
"""

import json
import resource
import sys
import time


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main(list_path: str, out_path: str, static: bool = False) -> None:
    sys.modules.setdefault("sounddevice", None)
    import cv2
    import mediapipe as mp
    import numpy as np

    items = []
    with open(list_path) as f:
        for line in f:
            cam, path = line.rstrip("\n").split("\t")
            with open(path, "rb") as g:
                items.append((cam, g.read()))
    poses = {}

    def one(cam: str, data: bytes):
        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        h, w = bgr.shape[:2]
        r = poses[cam].process(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        if r.pose_landmarks is None:
            return None
        return [[p.x * w - 0.5, p.y * h - 0.5] for p in r.pose_landmarks.landmark]

    timed = []
    for cam, data in items:
        if static:
            cam = "static"
        if cam not in poses:
            poses[cam] = mp.solutions.pose.Pose(model_complexity=1, static_image_mode=static)
            one(cam, data)
        else:
            timed.append((cam, data))
    landmarks = []
    c0, w0 = cpu_s(), time.perf_counter()
    for cam, data in timed:
        landmarks.append(one("static" if static else cam, data))
    wall, cpu = time.perf_counter() - w0, cpu_s() - c0
    with open(out_path, "w") as f:
        json.dump({"images": len(timed), "wall_s": wall, "cpu_s": cpu, "landmarks": landmarks}, f)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], len(sys.argv) > 3 and sys.argv[3] == "static")
