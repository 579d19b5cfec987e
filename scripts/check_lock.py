"""Check that this Python environment holds exactly the packages of a lock file (run by scripts/setup.sh).

Usage: python scripts/check_lock.py LOCK [--sync]
Compares every installed distribution (pip itself and the editable siu3r aside) with the lock's `name==version`
pins; exit 1 listing the differences. --sync first uninstalls what the lock does not name (left by an earlier
lock or by hand), so the environment is exactly the lock afterwards.
"""

from __future__ import annotations

import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s\\;]+)")
OURS = {"pip", "siu3r"}


def norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def locked(path: Path) -> dict[str, str]:
    return {norm(m.group(1)): m.group(2) for line in path.read_text().splitlines() if (m := PIN.match(line))}


def installed() -> dict[str, str]:
    return {
        norm(d.metadata["Name"]): d.version for d in metadata.distributions() if norm(d.metadata["Name"]) not in OURS
    }


def main(argv: list[str]) -> int:
    if not argv or argv[0].startswith("-"):
        print(__doc__, file=sys.stderr)
        return 2
    want = locked(Path(argv[0]))
    if "--sync" in argv:
        extra = sorted(set(installed()) - set(want))
        if extra:
            subprocess.run([sys.executable, "-m", "pip", "uninstall", "-y", "-q", *extra], check=True)
    have = installed()
    diff = [
        f"{n}: installed {have.get(n, '-')}, locked {want.get(n, '-')}"
        for n in sorted(set(want) | set(have))
        if have.get(n) != want.get(n)
    ]
    if diff:
        print(f"error: this environment differs from {argv[0]}:\n  " + "\n  ".join(diff), file=sys.stderr)
        return 1
    print(f"environment = {argv[0]} ({len(want)} packages, exact versions)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
