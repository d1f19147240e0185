"""Writes the bundled examples of the dynamic-world classes (sdpteam.classes):

    python scenarios/generate_classes.py      # -> scenarios/<name>.toml (committed)

Each file is one seeded instance; sdpteam.classes makes any number of others.
"""

import re
from pathlib import Path

from sdpteam import classes

EXAMPLES = {
    "chase": classes.chase(seed=12, n=8, chasers=3, ratio=0.8),
    "cross_fast": classes.cross(seed=11, speed=2.0, crossers=6),
    "head_on": classes.head_on(seed=0, per_row=4),
    "star_24": classes.irregular(seed=0, n=24, shape="star"),
    "patrol": classes.patrol(seed=6, speed=1.2, max_accel=1.0),
    "lattice_64_realtime": classes.lattice(side=8, mode="realtime", epochs=150),
}


def main() -> list[Path]:
    here = Path(__file__).resolve().parent
    out = []
    for name, text in EXAMPLES.items():
        path = here / f"{name}.toml"
        path.write_text(re.sub(r'^name = ".*"$', f'name = "{name}"', text, count=1, flags=re.M))
        out.append(path)
    return out


if __name__ == "__main__":
    for p in main():
        print(p)
