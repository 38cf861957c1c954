#!/usr/bin/env python3
"""Sums a chrome://tracing file written by bench_train --profile by operator: self time (an op's
time minus the ops it called, per thread), calls and share of the step, largest first.

  bench/profile_summary.py PROFILE.vitb_small.16.json [--top 25]
"""
import argparse
import collections
import json


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("trace")
    parser.add_argument("--top", type=int, default=25)
    args = parser.parse_args()
    with open(args.trace) as f:
        data = json.load(f)
    events = data["traceEvents"] if isinstance(data, dict) else data
    spans = [e for e in events if e.get("ph") == "X" and "dur" in e]
    by_thread = collections.defaultdict(list)
    for e in spans:
        by_thread[e.get("tid", 0)].append(e)
    self_us = collections.Counter()
    calls = collections.Counter()
    wall = 0.0
    for tid, items in by_thread.items():
        items.sort(key=lambda e: (float(e["ts"]), -float(e["dur"])))
        stack = []  # [end, name, child time]
        def close(entry):
            end, name, children, dur = entry
            self_us[name] += dur - children
            if stack:
                stack[-1][2] += dur
        for e in items:
            ts, dur = float(e["ts"]), float(e["dur"])
            while stack and stack[-1][0] <= ts:
                close(stack.pop())
            stack.append([ts + dur, e["name"], 0.0, dur])
            calls[e["name"]] += 1
        while stack:
            close(stack.pop())
        if items:
            wall = max(wall, max(float(e["ts"]) + float(e["dur"]) for e in items) -
                       min(float(e["ts"]) for e in items))
    total = sum(self_us.values())
    print(f"{len(spans)} events, {total / 1e6:.2f} s of operator self time, {wall / 1e6:.2f} s wall")
    for name, us in self_us.most_common(args.top):
        print(f"{100 * us / total:6.1f}%  {us / 1e6:8.3f} s  {calls[name]:6d}  {name}")


if __name__ == "__main__":
    main()
