#!/usr/bin/env python3
"""gaitkit's detectors on the Fukuchi 2018 trial it ships, scored as
tests/gait.rs scores ours: each annotated interior heel strike (the
near-duplicate left strike merged, strikes in the first 0.1 s left out)
against the nearest detected heel strike of that side, in ms.

Usage (gaitkit from PyPI, in a virtual environment):
    python3 -m venv /tmp/gk && /tmp/gk/bin/pip install gaitkit==1.5.0
    /tmp/gk/bin/python tests/data/gait/gaitkit_side_by_side.py
"""
import json
import os

import gaitkit

HERE = os.path.dirname(os.path.abspath(__file__))
FPS = 150.0


def strikes():
    with open(os.path.join(HERE, "fukuchi_healthy_annotations.json")) as f:
        ann = json.load(f)
    out = []
    for side in ("left", "right"):
        hs = sorted(ann["hs_frames"][side])
        kept = []
        for h in hs:
            if kept and h - kept[-1] < 0.15 * FPS:
                continue
            kept.append(h)
        out += [(side, h) for h in kept if h >= 0.1 * FPS]
    return out


def main():
    trial = gaitkit.load_example("healthy")
    rows = []
    for m in gaitkit.list_methods():
        try:
            r = gaitkit.detect(trial, method=m, auto_install_deps=False)
        except Exception as e:  # a method whose optional dependency is missing
            print(f"{m:14s} not run: {type(e).__name__}: {str(e)[:80]}")
            continue
        errs = []
        for side, h in strikes():
            det = r.hs_frames(side)
            errs.append(min(abs(d - h) for d in det) / FPS * 1e3 if det else float("inf"))
        mean = sum(errs) / len(errs)
        rows.append((mean, m, max(errs), errs))
    for mean, m, mx, errs in sorted(rows):
        print(f"{m:14s} heel strikes n = {len(errs)}: mean |error| {mean:5.1f} ms, max {mx:5.1f} ms; "
              + ", ".join(f"{e:.1f}" for e in errs))


if __name__ == "__main__":
    main()
