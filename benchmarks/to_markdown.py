"""Print a `sphcloth bench --json` report as the Markdown table of benchmarks/RESULTS.md.

Usage: python benchmarks/to_markdown.py benchmarks/table1-cpu.json
"""

import json
import sys


def main(path: str) -> str:
    report = json.load(open(path))
    env, results = report["environment"], report["results"]
    counts = sorted({r["requested_particles"] for r in results})
    scenes = list(dict.fromkeys(r["scene"] for r in results))
    by = {(r["scene"], r["requested_particles"]): r for r in results}
    lines = [
        f"`{report['command']}` on {env['device_name']} ({env['device']}), Warp {env['warp_version']}, "
        f"commit {env['commit']}, {env['threads']} thread(s).",
        "",
        "| scene | " + " | ".join(f"{n:,} particles: steps/s, ms/step (min-max)" for n in counts) + " |",
        "| --- | " + " | ".join("---" for _ in counts) + " |",
    ]
    for s in scenes:
        cells = []
        for n in counts:
            r = by.get((s, n))
            cells.append(
                f"{r['steps_per_s']:.1f}, {r['ms_per_step_median']:.2f} ({r['ms_per_step_min']:.2f}-"
                f"{r['ms_per_step_max']:.2f})"
                if r
                else ""
            )
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    base = {n: by.get(("fluid-only", n)) for n in counts}
    ratio = []
    for s in scenes:
        if s == "fluid-only":
            continue
        cells = [
            f"{by[(s, n)]['ms_per_step_median'] / base[n]['ms_per_step_median']:.2f}"
            if base[n] and (s, n) in by
            else ""
            for n in counts
        ]
        ratio.append(f"| {s} / fluid-only | " + " | ".join(cells) + " |")
    lines += [
        "",
        "| time ratio | " + " | ".join(f"{n:,}" for n in counts) + " |",
        "| --- | " + " | ".join("---" for _ in counts) + " |",
        *ratio,
    ]
    phases = list(results[0]["phases_ms"])
    lines += [
        "",
        "| scene | particles | " + " | ".join(phases) + " | B/particle |",
        "| --- | --- | " + " | ".join("---" for _ in phases) + " | --- |",
    ]
    for r in results:
        lines.append(
            f"| {r['scene']} | {r['particles']:,} | "
            + " | ".join(f"{r['phases_ms'][p]:.2f}" for p in phases)
            + f" | {r['device_bytes_per_particle']:.0f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    print(main(sys.argv[1]))
