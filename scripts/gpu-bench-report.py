#!/usr/bin/env python3
"""Turns the folder (or .tar.gz) that scripts/gpu-bench.sh wrote into the Markdown tables of
docs/PERFORMANCE.md: per table the device, driver, date and the command that produced it.

Usage: scripts/gpu-bench-report.py RESULTS_DIR_OR_TAR_GZ > summary.md

Only the standard library: it runs here, in CI and on the GPU machine alike. A step that
failed or wrote nothing is reported as such, never left out silently.
"""

import datetime
import json
import os
import sys
import tarfile
import tempfile


def load_json(path):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def read_text(path):
    try:
        with open(path, errors="replace") as f:
            return f.read()
    except OSError:
        return None


def steps(root):
    """steps.tsv as {name: (exit, seconds, timeout, command)}."""
    out = {}
    text = read_text(os.path.join(root, "steps.tsv")) or ""
    for line in text.splitlines()[1:]:
        parts = line.split("\t")
        if len(parts) >= 5:
            out[parts[0]] = (parts[1], parts[2], parts[3], parts[4])
    return out


def provenance_line(prov):
    if not prov:
        return "(no provenance recorded)"
    when = datetime.datetime.fromtimestamp(prov.get("unix_time", 0), datetime.timezone.utc)
    wg = "x".join(str(v) for v in prov.get("workgroup", []))
    restricted = ", restricted mode" if prov.get("restricted") else ""
    return (
        f"Device: {prov.get('device')} ({prov.get('device_type')}), driver {prov.get('driver')}, "
        f"Vulkan {prov.get('api_version')}; vkdeform {prov.get('vkdeform_version')} "
        f"{prov.get('profile')} build, workgroup {wg}{restricted}; "
        f"{when.strftime('%Y-%m-%d %H:%M UTC')}.\n\nCommand: `{prov.get('command')}`"
    )


def recorded_line(prov):
    """For the tables whose Markdown already names the device and the command."""
    if not prov:
        return "(no provenance recorded)"
    when = datetime.datetime.fromtimestamp(prov.get("unix_time", 0), datetime.timezone.utc)
    wg = "x".join(str(v) for v in prov.get("workgroup", []))
    return (
        f"Recorded {when.strftime('%Y-%m-%d %H:%M UTC')}; Vulkan {prov.get('api_version')}, "
        f"device type {prov.get('device_type')}, vkdeform {prov.get('vkdeform_version')}, workgroup {wg}."
    )


def step_note(st, name):
    s = st.get(name)
    if s is None:
        return f"*Step `{name}` did not run.*"
    code, secs, limit, _ = s
    if code == "0":
        return f"Step `{name}`: passed in {secs} s."
    if code == "skipped":
        return f"*Step `{name}` was skipped: the run's deadline had passed.*"
    if code in ("124", "137"):
        return f"*Step `{name}` ran past its timeout of {limit} s (exit {code}); see {name}.log.*"
    return f"*Step `{name}` failed with exit {code} after {secs} s; see {name}.log.*"


def stage_ms(report, prefix):
    for s in report.get("stages", []):
        if s["stage"].startswith(prefix) or prefix in s["stage"]:
            return s
    return None


def median(xs):
    xs = sorted(xs)
    if not xs:
        return float("nan")
    n = len(xs)
    return xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])


def profile_section(root, st):
    # Every profile step that ran, wrote a folder or a log, or was skipped.
    names = [d for d in os.listdir(root) if d.startswith("profile-") and os.path.isdir(os.path.join(root, d))]
    names += [n[:-4] for n in os.listdir(root) if n.startswith("profile-") and n.endswith(".log")]
    names += [n for n in st if n.startswith("profile-")]
    rows, provs, notes = [], [], []
    for n in sorted(set(names)):
        r = load_json(os.path.join(root, n, "bench.json"))
        if r is None:
            notes.append(step_note(st, n))
            continue
        provs.append(r["provenance"])

        def ms(prefix):
            s = stage_ms(r, prefix)
            return f"{s['median_ms']:.3f}" if s else "-"

        cm = stage_ms(r, "ChainMail")
        frame = median(r.get("frame_ms", []))
        cpu = r.get("cpu", {})
        rows.append(
            "| {mode} | {g}³ {storage} | {w}×{h} | {illum} | {m} | {cm} ({passes}) | {chk} | {relax} | {inv} | {ren} | "
            "{frame:.3f} | {fps:.1f} | {copy:.1f} | {fwd:.1e} / {inv_d:.1e} |".format(
                mode=r["mode"],
                g=r["grid"],
                storage=r["storage"],
                w=r["viewport"][0],
                h=r["viewport"][1],
                illum="on" if r["illumination"] else "off",
                m=ms("1 manipulation"),
                cm=f"{cm['median_ms']:.3f}" if cm else "-",
                passes=cm["passes"] if cm else "-",
                chk=ms("checks"),
                relax=ms("3 relaxation"),
                inv=ms("4 inversion"),
                ren=ms("5 rendering"),
                frame=frame,
                fps=1000.0 / frame if frame > 0 else float("nan"),
                copy=r["copy"]["gbps"],
                fwd=cpu.get("forward_max_diff_h", float("nan")),
                inv_d=cpu.get("inverse_max_diff_h", float("nan")),
            )
        )
    out = ["## Where the time goes: `bench`, one demo frame stage by stage", ""]
    if provs:
        out += [provenance_line(provs[0]), ""]
        if len(provs) > 1:
            out += [
                "The other rows: the same command with that row's `--grid`, `--size`, `--mode` and "
                "`--out` (each row's command: steps.tsv and its bench.json).",
                "",
            ]
    out += [
        "Median GPU ms over the timed iterations (timestamp queries); frame = all five stages; "
        "copy = the copy kernel's GB/s on the same device; the last column is the verified "
        "warm-up frame's largest GPU/CPU-reference difference, forward / inverse grid, in h.",
        "",
        "| mode | grid | viewport | illumination | manipulation | ChainMail (passes) | checks | relaxation "
        "| inversion | rendering | frame ms | fps | copy GB/s | GPU vs CPU (h) |",
        "| --- | --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    out += rows if rows else ["| (no profile step wrote a report) |||||||||||||| "]
    out += [""] + notes
    return out


def md_section(root, st, step, title, json_name, md_name):
    out = [f"## {title}", ""]
    doc = load_json(os.path.join(root, step, json_name))
    md = read_text(os.path.join(root, step, md_name))
    if doc is None or md is None:
        return out + [step_note(st, step), ""]
    out += [recorded_line(doc.get("provenance")), "", md.strip(), "", step_note(st, step), ""]
    return out


def log_excerpt(root, st, step, prefixes):
    """A step's command and the lines of its log that start with one of `prefixes`."""
    log = read_text(os.path.join(root, f"{step}.log"))
    if log is None:
        return [step_note(st, step), ""]
    cmd = st.get(step, ("", "", "", "(unknown)"))[3]
    keep = [l for l in log.splitlines() if l.startswith(prefixes)]
    return [f"Command: `{cmd}`", ""] + [f"- {l}" for l in keep] + [""]


def chainmail_section(root, st):
    out = ["## ChainMail: block schedule against the global rule (`bench --schedule`)", ""]
    for sched in ("block", "global"):
        out += log_excerpt(root, st, f"chainmail-{sched}",
                           ("| 2 ChainMail", "ChainMail (", "the paper's global rule", "CPU references"))
    out += ["## Relaxation: red-black passes against blocks (`bench --relax-schedule`), and runs along z (`--z-run`)", ""]
    for step in ("chainmail-block", "relax-block", "relax-z-run"):
        out += log_excerpt(root, st, step, ("| 3 relaxation", "relaxation ("))
    return out


def demo_section(root, st):
    out = ["## The demo under validation", ""]
    log = read_text(os.path.join(root, "demo.log"))
    if log is None:
        return out + [step_note(st, "demo"), ""]
    cmd = st.get("demo", ("", "", "", "(unknown)"))[3]
    lines = log.splitlines()
    table = [l for l in lines if l.startswith("|")]
    verdict = [l for l in lines if l.startswith("validation messages:")]
    out += [f"Command: `{cmd}`", ""]
    out += table + [""]
    out += [f"**{verdict[-1]}**" if verdict else "**No validation verdict in demo.log: the demo did not finish.**", ""]
    out += [step_note(st, "demo"), ""]
    return out


def main():
    if len(sys.argv) != 2:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    src = sys.argv[1]
    tmp = None
    root = src
    if os.path.isfile(src):
        tmp = tempfile.TemporaryDirectory()
        with tarfile.open(src) as t:
            try:
                t.extractall(tmp.name, filter="data")
            except TypeError:  # Python without extraction filters (before 3.11.4)
                t.extractall(tmp.name)
        entries = os.listdir(tmp.name)
        root = os.path.join(tmp.name, entries[0]) if len(entries) == 1 else tmp.name
    if not os.path.isdir(root):
        print(f"gpu-bench-report.py: {src} is neither a results folder nor a .tar.gz of one", file=sys.stderr)
        return 2
    st = steps(root)
    env = read_text(os.path.join(root, "env.txt")) or "(no env.txt)"
    info = read_text(os.path.join(root, "info", "info.txt")) or "(no info/info.txt)"
    out = ["# vkdeform on a real GPU: scripts/gpu-bench.sh", ""]
    out += ["## The machine", "", "```", env.strip(), "```", ""]
    out += ["## Steps", "", "| step | exit | seconds | timeout |", "| --- | --- | ---: | ---: |"]
    out += [f"| {n} | {s[0]} | {s[1]} | {s[2]} |" for n, s in st.items()]
    out += ["", "## `vkdeform info`", "", "```", info.strip(), "```", ""]
    out += demo_section(root, st)
    out += profile_section(root, st)
    out += [""]
    out += md_section(root, st, "table1", "The paper's Table 1: `bench --table1`", "table1.json", "table1.md")
    out += md_section(
        root, st, "table1-goal", "Table 1 at the goal's size: `bench --table1 --grids 256 --size 1024`",
        "table1.json", "table1.md",
    )
    out += md_section(root, st, "bricks", "Bricked against dense: `bench --bricks --uniform`", "bricks.json", "bricks.md")
    out += md_section(root, st, "tradeoff", "What accuracy costs: `tradeoff`", "tradeoff.json", "tradeoff.md")
    out += md_section(root, st, "skipping", "Empty-space skipping: `bench --skipping`", "skipping.json", "skipping.md")
    out += md_section(root, st, "layouts", "Storage images against buffers: `bench --layouts`", "layouts.json", "layouts.md")
    out += chainmail_section(root, st)
    print("\n".join(out))
    if tmp:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
