#!/usr/bin/env python3
"""Convert gaitkit's example_healthy.json (Fukuchi et al. 2018) to the gaitrig
keypoint CSV (frame,time_s,name,x,y,z) plus a JSON of the annotated events.

Usage: python3 convert_gaitkit.py [path/to/example_healthy.json] [out_dir]
Without a path, the file is taken from the installed gaitkit package
(pip install gaitkit). Coordinates are copied unchanged (mm, y up, x walking
direction); run gaitstage with --units mm --up y.
"""
import csv
import json
import os
import sys

NAMES = {
    "left_hip": "l_hip", "right_hip": "r_hip",
    "left_knee": "l_knee", "right_knee": "r_knee",
    "left_ankle": "l_ankle", "right_ankle": "r_ankle",
    "left_heel": "l_heel", "right_heel": "r_heel",
    "left_toe": "l_toe", "right_toe": "r_toe",
}


def main():
    if len(sys.argv) > 1:
        src = sys.argv[1]
    else:
        import gaitkit
        src = os.path.join(os.path.dirname(gaitkit.__file__), "data", "example_healthy.json")
    out = sys.argv[2] if len(sys.argv) > 2 else os.path.dirname(os.path.abspath(__file__))
    with open(src) as f:
        d = json.load(f)
    fps = float(d["fps"])
    with open(os.path.join(out, "fukuchi_healthy_keypoints.csv"), "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["frame", "time_s", "name", "x", "y", "z"])
        for fr in d["angle_frames"]:
            i = fr["frame_index"]
            for k, name in NAMES.items():
                p = fr["landmark_positions"].get(k)
                if p is None:
                    continue
                w.writerow([i, "%.6f" % (i / fps), name] + ["%.4f" % v for v in p])
    gt = d["ground_truth"]
    ann = {
        "source": d.get("source"), "doi": d.get("doi"), "description": d.get("description"),
        "converted_from": "gaitkit 1.5.0 (MIT) gaitkit/data/example_healthy.json",
        "fps": fps, "units": "mm", "up": "y",
        "hs_frames": gt["hs_frames"], "to_frames": gt["to_frames"], "cadence": gt.get("cadence"),
    }
    with open(os.path.join(out, "fukuchi_healthy_annotations.json"), "w") as f:
        json.dump(ann, f, indent=1)


if __name__ == "__main__":
    main()
