"""Import what device calls of `experiments/lent_gpu.sh` returned into one results folder.

Each call of `lent_gpu.sh` comes back as ``res.tgz`` (its run folders under /tmp/r, less checkpoints and demo
datasets, with ``cmd.txt``, ``date.txt``, ``smi.txt``, ``log.txt``, ``commit.txt`` and ``gpu.txt``). A run that
spanned several calls (``--resume``) has one archive a call. This writes, into a new ``--dest``:

* ``cmd_callK.txt``, ``date_callK.txt``, ``smi_callK.txt`` and ``log_callK.txt`` of each call K (1, 2, ... in the
  order given); the log with tqdm's carriage-return redraws split into lines and each progress bar kept once, at
  its last state (the text a program printed right after a bar, on the bar's line, is kept on its own line);
* ``commit.txt`` and ``gpu.txt`` of the last call, and the last call's run folder: with ``--run PATH`` (inside the
  archive) that folder's files at the top of ``--dest``; without it, the one folder holding a ``summary.json``
  if there is exactly one, else every such folder under its own name; and the script's ``results.json`` and
  ``comparison.json`` (the ones nearest the archive's top, outside the run folders);
* every returned GIF as an MP4 (``gif_to_mp4.py``; the device has no ffmpeg), when imageio's ffmpeg plugin is
  installed (``pip install -e ".[video]"``); else the GIFs stay and a line says so.

    python experiments/import_results.py /work/.device/2/res.tgz /work/.device/3/res.tgz \\
        --dest results/h100_2026-12-24_language_conditioned_pouring --run lc/generated/pouring_generator_genflowrl

Rollouts (``rollout_*.npz``) are copied; render them with ``gfrl render --rollout X.npz --out X.mp4``.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import os
import re
import shutil
import tarfile
import tempfile

import tyro
from gif_to_mp4 import convert as gif_to_mp4  # experiments/gif_to_mp4.py (this script's folder is on sys.path)

CALL_FILES = ("cmd", "date", "smi", "log")
"""lent_gpu.sh's per-call files, written here as ``NAME_callK.txt``."""
LAST_CALL_FILES = ("commit.txt", "gpu.txt")
TOP_FILES = ("results.json", "comparison.json")

# a tqdm bar: "desc:  49%|████▊     | 14.7M/30.3M [05:51<06:11, 42.0kstep/s, succ=0.00]"; what follows its "]"
# on the same line is text printed after the bar without a newline
_BAR = re.compile(r"^(?P<bar>[^|\n]*\d+%\|[^|]*\|[^\[\n]*\[[^\]\n]*\])(?P<rest>.*)$")
_TAG = re.compile(r"(?<!^)(?=\[(gfrl|demo_conditioned|language_conditioned)\] )")


@dataclasses.dataclass(frozen=True)
class Args:
    calls: tyro.conf.Positional[tuple[str, ...]]
    """The calls' ``res.tgz`` archives, first call first."""
    dest: str
    """The results folder to write (``results/{h100|h200}_DATE_NAME``); must not exist or be empty."""
    run: str = ""
    """The run folder inside the last archive whose files go to the top of ``--dest`` (default: the one
    folder holding a summary.json, if there is one)."""
    convert_gifs: bool = True
    """Write each returned GIF as an MP4 beside it and drop the GIF (needs imageio's ffmpeg plugin)."""


def clean_log(text: str) -> str:
    """A device log with tqdm's redraws made readable: each bar once, at its last state, in place of its run of
    redraws; text printed on a bar's line after it, and ``[gfrl] ...``-style messages glued to other output,
    each on their own line; blank lines dropped."""
    out: list[str] = []
    bar_open = False  # the last line kept is a bar whose later redraws replace it
    for line in _TAG.sub("\n", text.replace("\r", "\n")).split("\n"):
        m = _BAR.match(line)
        if m:
            if bar_open:
                out[-1] = m["bar"].rstrip()
            else:
                out.append(m["bar"].rstrip())
            bar_open = True
            rest = m["rest"].strip()
            if rest:
                out.append(rest)
                bar_open = False
            continue
        if line.strip():
            out.append(line.rstrip())
            bar_open = False
    return "\n".join(out) + "\n"


def _extract(path: str, into: str) -> str:
    if not os.path.isfile(path):
        raise SystemExit(f"no archive at {path!r}: pass the calls' res.tgz files (the device tool's `files`)")
    with tarfile.open(path) as tar:
        tar.extractall(into, filter="data")
    return into


def run_folders(root: str) -> list[str]:
    """Folders under ``root`` (relative paths, sorted) that hold a run's ``summary.json``."""
    found = []
    for dirpath, _, files in os.walk(root):
        if "summary.json" in files and dirpath != root:
            found.append(os.path.relpath(dirpath, root))
    return sorted(found)


def shallowest(root: str, name: str, skip: list[str]) -> str | None:
    """The path of the file ``name`` nearest ``root`` (fewest folders down, then by path), outside the folders
    ``skip`` (relative to ``root``); None if there is none."""
    hits = []
    for dirpath, _, files in os.walk(root):
        rel = os.path.relpath(dirpath, root)
        if name in files and not any(rel == s or rel.startswith(s + os.sep) for s in skip):
            hits.append((0 if rel == "." else rel.count(os.sep) + 1, rel))
    return os.path.join(root, min(hits)[1], name) if hits else None


def _copy_tree(src: str, dst: str) -> None:
    for name in os.listdir(src):
        s, d = os.path.join(src, name), os.path.join(dst, name)
        if os.path.isdir(s):
            shutil.copytree(s, d, dirs_exist_ok=True)
        else:
            shutil.copy2(s, d)


def import_calls(calls: tuple[str, ...], dest: str, run: str = "", convert_gifs: bool = True) -> list[str]:
    """Write ``calls`` (res.tgz paths, first call first) into ``dest`` as the module docstring says; returns the
    files written (relative to ``dest``)."""
    if not calls:
        raise SystemExit("give the calls' res.tgz archives, first call first")
    if os.path.isdir(dest) and os.listdir(dest):
        raise SystemExit(f"{dest!r} exists and is not empty: pick a new results folder")
    os.makedirs(dest, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        roots = [_extract(p, os.path.join(tmp, str(k))) for k, p in enumerate(calls, start=1)]
        for k, root in enumerate(roots, start=1):
            for name in CALL_FILES:
                src = os.path.join(root, f"{name}.txt")
                if not os.path.isfile(src):
                    continue
                with open(src, errors="replace") as f:
                    text = f.read()
                with open(os.path.join(dest, f"{name}_call{k}.txt"), "w") as f:
                    f.write(clean_log(text) if name == "log" else text)
        last = roots[-1]
        for name in LAST_CALL_FILES:
            if os.path.isfile(os.path.join(last, name)):
                shutil.copy2(os.path.join(last, name), os.path.join(dest, name))
        folders = run_folders(last)
        for name in TOP_FILES:  # the shallowest one outside the run folders (a script's table of its runs)
            found = shallowest(last, name, folders)
            if found is not None:
                shutil.copy2(found, os.path.join(dest, name))
        if run:
            if not os.path.isdir(os.path.join(last, run)):
                raise SystemExit(f"--run {run!r} is not in the last archive; its run folders: {folders or 'none'}")
            _copy_tree(os.path.join(last, run), dest)
        elif len(folders) == 1:
            _copy_tree(os.path.join(last, folders[0]), dest)
        else:
            for rel in folders:
                shutil.copytree(os.path.join(last, rel), os.path.join(dest, os.path.basename(rel)),
                                dirs_exist_ok=True)
    gifs = sorted(os.path.join(d, n) for d, _, files in os.walk(dest) for n in files if n.endswith(".gif"))
    if gifs and convert_gifs:
        if importlib.util.find_spec("imageio_ffmpeg") is None:
            print(f"[import_results] {len(gifs)} GIF(s) kept: no imageio-ffmpeg here (pip install -e \".[video]\")")
        else:
            for g in gifs:
                gif_to_mp4(g, remove=True)
    return sorted(os.path.relpath(os.path.join(d, n), dest) for d, _, files in os.walk(dest) for n in files)


def main(a: Args) -> None:
    files = import_calls(a.calls, a.dest, a.run, a.convert_gifs)
    print(f"[import_results] {len(files)} files in {a.dest}:")
    for f in files:
        if "/tb/" not in f"/{f}":
            print(f"  {f}")


if __name__ == "__main__":
    main(tyro.cli(Args))
