"""A robot asks TidySim where things go.

The robot's perception gives, for each object it sees, a name and a pose on the table (x, y in
metres from the table's centre, yaw in radians) -- here as a small JSON file or the built-in
sample. Objects it knows are already where this user keeps them are marked `"placed": true`;
the others are lying around. It sends how it has seen the user keep tables before (example
arrangements: scenes of the study, or tables it observed itself) and gets back the tidy target
arrangement for *this* user: a pose per object still to be put away, completing the table around
the placed ones, from the study's active model (or --method, e.g. Weighted-kNN-Regression --k 1).

    export TIDYSIM_URL=http://127.0.0.1:8000 TIDYSIM_KEY=tsk_...   # a researcher key
    python examples/robot_client.py --study demo                  # the built-in sample scene
    python examples/robot_client.py --study demo --observed seen.json --examples usual.json

`seen.json`:     {"surface": [1.4, 0.7], "objects": [{"name": "coffee mug", "x": 0.3, "y": 0.1,
                  "yaw": 0.0, "size": [0.09, 0.09, 0.1], "placed": false}, ...]}  (size optional, metres)
`usual.json`:    [{"scene": "office", "placements": [{"object": "mug", "x": 0.35, "y": 0.1}, ...]},
                  {"surface": [1.2, 0.8], "objects": [{"name": "desk lamp", "x": -0.5, "y": 0.3}, ...]}]
                 (arrangements of stored scenes, or tables the robot saw tidy: names + poses)

Names may be any words: the answer lists the names TidySim had to approximate (unknown words).
It calls the API through TidySim's client (server/client.py), which needs only httpx: on a robot's
computer, `pip install httpx` and copy that file into a folder `server/` beside this script (or
install tidysim).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from server.client import ApiRejected, ApiUnavailable, Client

SAMPLE_OBSERVED = {
    "surface": [1.4, 0.7],
    "objects": [
        {"name": "laptop", "x": 0.0, "y": 0.15, "yaw": 0.0, "size": [0.33, 0.23, 0.02], "placed": True},
        {"name": "coffee mug", "x": 0.05, "y": -0.28, "yaw": 2.0, "size": [0.09, 0.09, 0.1]},
        {"name": "notepad", "x": 0.52, "y": 0.19, "yaw": -0.4, "size": [0.15, 0.21, 0.01]},
        {"name": "pen", "x": -0.1, "y": 0.05, "yaw": 1.1, "size": [0.14, 0.01, 0.01]},
        {"name": "stapler", "x": 0.3, "y": -0.05, "yaw": 0.2, "size": [0.16, 0.04, 0.05]},
    ],
}
# How this user keeps their desk: their arrangement of the study's office scene, and a side table
# the robot saw tidy yesterday (an inline scene: names and poses).
SAMPLE_EXAMPLES = [
    {
        "scene": "office",
        "placements": [
            {"object": "monitor", "x": 0.0, "y": 0.2},
            {"object": "keyboard", "x": 0.0, "y": -0.12},
            {"object": "mouse", "x": 0.28, "y": -0.12},
            {"object": "mug", "x": 0.45, "y": 0.05},
            {"object": "notepad", "x": -0.4, "y": -0.1},
            {"object": "pen", "x": -0.28, "y": -0.1, "yaw": 1.57},
        ],
    },
    {
        "surface": [0.8, 0.5],
        "objects": [
            {"name": "desk lamp", "x": -0.25, "y": 0.1},
            {"name": "paperback book", "x": 0.1, "y": -0.05},
            {"name": "reading glasses", "x": 0.25, "y": 0.1, "yaw": 0.3},
        ],
    },
]


def tidy_targets(
    base_url: str, key: str, study: str, observed: dict, examples: list[dict], method: str | None, k: int | None = None
) -> dict:
    """Ask /predict where the objects not yet placed go (the placed ones are sent as observed)."""
    objects = []
    for o in observed["objects"]:
        sent = {"name": o["name"], **({"size": o["size"]} if o.get("size") else {})}
        if o.get("placed"):
            sent |= {"x": o["x"], "y": o["y"], "yaw": o.get("yaw", 0.0)}
        objects.append(sent)
    body = {"study": study, "examples": examples, "target": {"objects": objects, "surface": observed.get("surface")}}
    body |= {name: value for name, value in (("method", method), ("k", k)) if value is not None}
    with Client.connect(base_url, token=key) as tidysim:
        try:
            return tidysim.predict(body)
        except ApiRejected as error:
            raise SystemExit(f"TidySim refused the request ({error.status}): {json.dumps(error.detail)}") from None
        except ApiUnavailable as error:
            raise SystemExit(f"TidySim at {base_url} is unavailable: {error}") from None


def main() -> int:
    parser = argparse.ArgumentParser(description="Post an observed scene to TidySim and print the tidy arrangement.")
    parser.add_argument("--url", default=os.environ.get("TIDYSIM_URL", "http://127.0.0.1:8000"))
    parser.add_argument("--key", default=os.environ.get("TIDYSIM_KEY"), help="researcher key (or TIDYSIM_KEY)")
    parser.add_argument("--study", required=True, help="the study whose model to use")
    parser.add_argument("--observed", help="JSON file: what the robot sees now (default: a sample desk)")
    parser.add_argument("--examples", help="JSON file: the user's example arrangements (default: a sample)")
    parser.add_argument("--method", help="a registered method instead of the active model, e.g. Pose-Graph")
    parser.add_argument("--k", type=int, help="neighbours, for the kNN methods")
    args = parser.parse_args()
    if not args.key:
        parser.error("give a researcher key with --key or TIDYSIM_KEY")
    observed = json.load(open(args.observed)) if args.observed else SAMPLE_OBSERVED
    examples = json.load(open(args.examples)) if args.examples else SAMPLE_EXAMPLES
    answer = tidy_targets(args.url, args.key, args.study, observed, examples, args.method, args.k)

    tidy = {pose["name"]: pose for pose in answer["poses"]}
    print(f"{answer['method']} (model v{answer['model_version']} of study {answer['study']!r}) says:")
    print(f"{'object':<16} {'now x, y, yaw':>22}   {'tidy x, y, yaw':>22}   move")
    for seen in observed["objects"]:
        now = f"{seen['x']:+6.2f} {seen['y']:+6.2f} {seen.get('yaw', 0.0):+6.2f}"
        pose = tidy.get(seen["name"].strip())
        if pose is None:  # placed: it stays
            print(f"{seen['name']:<16} {now}   {'(in place)':>22}   {0:5.1f} cm")
            continue
        distance = ((pose["x"] - seen["x"]) ** 2 + (pose["y"] - seen["y"]) ** 2) ** 0.5
        print(f"{seen['name']:<16} {now}   {pose['x']:+6.2f} {pose['y']:+6.2f} {pose['yaw']:+6.2f}   {100 * distance:5.1f} cm")
    for name in answer.get("approximated", []):
        print(
            f"note: {name['name']!r} has no word vector for {', '.join(name['unknown'])}; "
            f"placed as if it were {' / '.join(name['used'])}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
