#!/usr/bin/env python3
"""Writes a one-drone copy of a deployment file: only drone 0, its tracker, localizer and
guidance services, and the probe's topics of drone 0 (the one-drone step of
docs/src/performance.md, "One drone beside four").

    python3 tools/one-drone-config.py configs/default.toml target/one-drone.toml
"""
import re
import sys


def one_drone(src: str) -> str:
    out = []
    for b in re.split(r"(?m)^(?=\[\[drone\]\]|\[\[service\]\])", src):
        if b.startswith("[[drone]]"):
            m = re.search(r"(?m)^id = (\d+)", b)
        else:
            m = re.search(r'"--drone", "(\d+)"', b)
        if m and m.group(1) != "0":
            continue
        if '"probe"' in b:
            b = re.sub(r'"drone/[1-9][0-9]*/[a-z_]+",\s*', "", b)
            b = re.sub(r',\s*"drone/[1-9][0-9]*/[a-z_]+"', "", b)
        out.append(b)
    return "".join(out)


def main() -> int:
    if len(sys.argv) != 3:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    src, dst = sys.argv[1:]
    try:
        text = open(src).read()
    except OSError as e:
        print(f"error: {src}: {e.strerror}", file=sys.stderr)
        return 2
    with open(dst, "w") as f:
        f.write(one_drone(text))
    return 0


if __name__ == "__main__":
    sys.exit(main())
