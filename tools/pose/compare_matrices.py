# SPDX-License-Identifier: Apache-2.0 OR MIT
"""Side-by-side of two score-matrix directories (e.g. the BlazePose view
sweep and the SYNTHETIC simulation), as in docs/sweep.md.

    compare_matrices.py A_DIR B_DIR [A_NAME B_NAME]

Each directory holds scores.csv, scores_far_leg.csv, scores_near_leg.csv and
events.csv as `gaitstage simulate` writes them. Per phase (from the right
foot's events, as `gaitstage select`'s heatmap) the mean score of each
(angle, height) cell; the best and worst cells; then per view class (side
views at 75-105 and 255-285 deg, frontal 345-15, rear 165-195) the mean of
each matrix over all keyframes, and the Spearman rank correlation of the
two models' 168 per-camera means.
"""

import csv
import sys

PHASES = [("LR", "IC", "FF"), ("MS", "FF", "HR"), ("TS", "HR", "CIC"),
          ("PS", "CIC", "TO"), ("IS", "TO", "FA"), ("SW", "FA", "IC")]


def read_matrix(path):
    rows = [r for r in csv.reader(l for l in open(path) if not l.startswith("#"))]
    head, body = rows[0], rows[1:]
    cams = [(r[0], float(r[1]), float(r[2]), [float(x) for x in r[3:]]) for r in body]
    return cams


def read_events(path):
    ev = {}
    for r in csv.DictReader(open(path)):
        if r["foot"] in ("right", "R", "r"):
            ev[r["event"]] = int(r["keyframe"]) - 1  # 1-based in the file
    return ev


def phase_frames(ev, n):
    out = {}
    for name, a, b in PHASES:
        if a not in ev or b not in ev:
            continue
        a, b = ev[a], ev[b]
        out[name] = [f for f in range(n) if (a <= f < b) if a <= b] if a <= b else [f for f in range(n) if f >= a or f < b]
    return out


def mean(v):
    return sum(v) / len(v) if v else float("nan")


def view_class(angle):
    a = angle % 360
    if 75 <= a <= 105 or 255 <= a <= 285:
        return "side"
    if a >= 345 or a <= 15:
        return "frontal"
    if 165 <= a <= 195:
        return "rear"
    return "oblique"


def ranks(v):
    order = sorted(range(len(v)), key=lambda i: v[i])
    r = [0.0] * len(v)
    for k, i in enumerate(order):
        r[i] = k
    return r


def spearman(a, b):
    ra, rb = ranks(a), ranks(b)
    ma, mb = mean(ra), mean(rb)
    num = sum((x - ma) * (y - mb) for x, y in zip(ra, rb))
    den = (sum((x - ma) ** 2 for x in ra) * sum((y - mb) ** 2 for y in rb)) ** 0.5
    return num / den


def main(a_dir, b_dir, a_name="A", b_name="B"):
    for file, what in [("scores.csv", "subischial"), ("scores_far_leg.csv", "far leg"), ("scores_near_leg.csv", "near leg")]:
        print(f"\n## {what} ({file})\n")
        mats = {}
        for name, d in [(a_name, a_dir), (b_name, b_dir)]:
            m = read_matrix(f"{d}/{file}")
            ev = read_events(f"{d}/events.csv")
            mats[name] = (m, phase_frames(ev, len(m[0][3])))
        print(f"| phase | {a_name} best | {a_name} worst | {b_name} best | {b_name} worst |")
        print("|---|---|---|---|---|")
        for p, _, _ in PHASES:
            cells = []
            for name in (a_name, b_name):
                m, ph = mats[name]
                fr = ph.get(p, [])
                if not fr:
                    cells += ["-", "-"]
                    continue
                per = sorted(((mean([c[3][f] for f in fr]), c[0]) for c in m))
                cells += [f"{per[0][1]} ({per[0][0]:.0f} mm)", f"{per[-1][1]} ({per[-1][0]:.0f} mm)"]
            print(f"| {p} | " + " | ".join(cells) + " |")
        print(f"\n| view class | {a_name} mean mm | {b_name} mean mm |")
        print("|---|---|---|")
        for cls in ["side", "oblique", "frontal", "rear"]:
            vals = []
            for name in (a_name, b_name):
                m, _ = mats[name]
                vals.append(mean([x for c in m if view_class(c[2]) == cls for x in c[3]]))
            print(f"| {cls} | {vals[0]:.0f} | {vals[1]:.0f} |")
        print(f"\n| height m | {a_name} mean mm | {b_name} mean mm |")
        print("|---|---|---|")
        for h in sorted({c[1] for c in mats[a_name][0]}):
            vals = [mean([x for c in mats[n][0] if c[1] == h for x in c[3]]) for n in (a_name, b_name)]
            print(f"| {h:.1f} | {vals[0]:.0f} | {vals[1]:.0f} |")
        a_means = {c[0]: mean(c[3]) for c in mats[a_name][0]}
        b_means = {c[0]: mean(c[3]) for c in mats[b_name][0]}
        common = sorted(set(a_means) & set(b_means))
        print(f"\nSpearman rank correlation of the per-camera means ({len(common)} cameras): "
              f"{spearman([a_means[c] for c in common], [b_means[c] for c in common]):.2f}")


if __name__ == "__main__":
    main(*sys.argv[1:])
