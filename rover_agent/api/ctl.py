"""``rover-agent ctl``: the operator API from a shell or a script.

    rover-agent ctl --url http://127.0.0.1:8080 status [--json]
    rover-agent ctl target get [--format json|csv|png] [--out FILE]
    rover-agent ctl target put FILE [--team T]     # a grid as text (commas or whitespace), .npy,
                                                   # .png (brightness), or a .json PUT body
    rover-agent ctl target clear
    rover-agent ctl marker list | add KIND X Y [--weight W] [--id ID] [--latlon] | rm ID
    rover-agent ctl obstacle list | add [--id ID] (--xy "X,Y X,Y ..." | --latlon "LAT,LON ..." | --file FILE)
                             | remove ID
    rover-agent ctl stop | recall | resume

The token comes from ``--token`` or ``ROVER_AGENT_TOKEN``; the URL from ``--url`` or
``ROVER_AGENT_URL``. Any failure prints one line to stderr and exits non-zero (1 for a
refusal by the rover, 2 for bad usage or an unreachable rover), so scripts can rely on it.
"""

from __future__ import annotations

import argparse
import json
import os
import ssl
import sys
from pathlib import Path
from typing import Any

import httpx

DEFAULT_URL = "http://127.0.0.1:8080"


class CtlError(Exception):
    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--url", default=os.environ.get("ROVER_AGENT_URL", DEFAULT_URL), help="the rover's API")
    parser.add_argument("--token", default=os.environ.get("ROVER_AGENT_TOKEN"), help="bearer token (or ROVER_AGENT_TOKEN)")
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds per request")
    parser.add_argument("--cacert", type=Path, default=os.environ.get("ROVER_AGENT_CACERT"),
                        help="for an https:// rover: trust this certificate (a rover's tls-cert.pem, or its CA); "
                             "default: the system's trusted CAs (or ROVER_AGENT_CACERT)")
    parser.add_argument("--json", action="store_true", help="print the JSON answer as it is")
    sub = parser.add_subparsers(dest="ctl", metavar="ACTION", required=True)
    sub.add_parser("status", help="this rover, its target and its peers")
    target = sub.add_parser("target", help="get, put or clear the target").add_subparsers(dest="op", required=True)
    get = target.add_parser("get", help="the active target")
    get.add_argument("--format", choices=("json", "csv", "png"), default="json")
    get.add_argument("--out", type=Path, help="write to this file instead of stdout")
    put = target.add_parser("put", help="set the target from a file")
    put.add_argument("file", type=Path, help="grid as text (commas or whitespace), .npy array, .png image, or a .json PUT body")
    put.add_argument("--team", help="the team it is for")
    target.add_parser("clear", help="back to uniform exploration (a new, flat target)")
    marker = sub.add_parser("marker", help="list, add or remove markers").add_subparsers(dest="op", required=True)
    marker.add_parser("list")
    add = marker.add_parser("add", help="KIND (ee|dd) X Y in field metres, or LAT LON with --latlon")
    add.add_argument("kind", choices=("ee", "dd"))
    add.add_argument("a", type=float)
    add.add_argument("b", type=float)
    add.add_argument("--latlon", action="store_true", help="A B are latitude and longitude")
    add.add_argument("--weight", type=float, default=1.0)
    add.add_argument("--id")
    rm = marker.add_parser("rm", help="remove a marker")
    rm.add_argument("id")
    obstacle = sub.add_parser("obstacle", help="list, add or remove the team's buildings").add_subparsers(
        dest="op", required=True)
    obstacle.add_parser("list", help="the buildings in force, outlines in field metres")
    oadd = obstacle.add_parser("add", help="add a building: its outline in field metres, in lat/lon, or a JSON body")
    oadd.add_argument("--id", help="its id (1-32 letters, digits, '.', '_', '-'); the rover makes one if left out")
    outline = oadd.add_mutually_exclusive_group(required=True)
    outline.add_argument("--xy", metavar='"X,Y X,Y ..."', help="vertices in field metres (x east, y north of the SW corner)")
    outline.add_argument("--latlon", metavar='"LAT,LON ..."', help="vertices as latitude,longitude in degrees")
    outline.add_argument("--file", type=Path, help="a POST /api/obstacles JSON body ({\"polygon\"|\"latlon\": [...]})")
    orm = obstacle.add_parser("remove", aliases=["rm"], help="remove a building")
    orm.add_argument("id")
    for kind in ("stop", "recall", "resume"):
        sub.add_parser(kind, help=f"send {kind.upper()} to the team")


def _grid_body(path: Path, team: str | None) -> tuple[bytes, str, dict[str, str]]:
    """A target file -> (body, content type, query) for ``PUT /api/target``.

    Read and checked here with the product's one grid reader (``rover_agent.gridfile``: text
    with commas or whitespace, NPY, PNG, or a JSON body), so a bad file is a one-line error
    naming the file and its line before anything is sent.
    """
    from rover_agent import gridfile

    try:
        body = gridfile.read_target(path)
    except gridfile.GridFileError as exc:
        raise CtlError(str(exc), 2) from None
    if team:
        body = {**body, "team": team}
    return json.dumps(body).encode(), "application/json", {}


def _points(text: str, option: str) -> list[list[float]]:
    """``"a,b a,b ..."`` (spaces or ';' between vertices) -> [[a, b], ...]; a usage error otherwise.

    Only the shape is checked here: how many vertices and whether the outline fits the
    field is the rover's to say, so the operator sees the same answer as from the API.
    """
    out: list[list[float]] = []
    for item in text.replace(";", " ").split():
        parts = item.split(",")
        try:
            if len(parts) != 2:
                raise ValueError
            a, b = float(parts[0]), float(parts[1])
        except ValueError:
            raise CtlError(f"{option}: {item!r} is not a vertex 'A,B' of two numbers", 2) from None
        out.append([a, b])
    if not out:
        raise CtlError(f"{option}: no vertices given", 2)
    return out


def _obstacle_body(args: argparse.Namespace) -> dict[str, Any]:
    """The ``POST /api/obstacles`` body of ``obstacle add``; ``--id`` wins over a file's id."""
    if args.file is not None:
        try:
            body = json.loads(args.file.read_text())
        except (OSError, ValueError) as exc:
            raise CtlError(f"{args.file}: {exc}", 2) from None
        if not isinstance(body, dict):
            raise CtlError(f"{args.file}: expected a JSON object with 'polygon' or 'latlon'", 2)
    elif args.xy is not None:
        body = {"polygon": _points(args.xy, "--xy")}
    else:
        body = {"latlon": _points(args.latlon, "--latlon")}
    if args.id:
        body["id"] = args.id
    return body


def _obstacles(args: argparse.Namespace, client: httpx.Client, auth: dict[str, str]) -> None:
    if args.op == "list":
        doc = _check(client.get("/api/obstacles")).json()
        if args.json:
            print(json.dumps(doc))
            return
        print(f"obstacles v{doc.get('version')}@{doc.get('origin') or '-'} ({doc.get('source')}): "
              f"{len(doc['obstacles'])}")
        for o in doc["obstacles"]:
            outline = " ".join(f"{x:.1f},{y:.1f}" for x, y in o["polygon"])
            print(f"{o['id']:<24} {outline}")
        return
    if args.op == "add":
        doc = _check(client.post("/api/obstacles", json=_obstacle_body(args), headers=auth)).json()
        print(json.dumps(doc) if args.json else doc["obstacle_id"])
        return
    doc = _check(client.delete(f"/api/obstacles/{args.id}", headers=auth)).json()
    print(json.dumps(doc) if args.json else f"removed {args.id}")


def _check(r: httpx.Response) -> httpx.Response:
    if r.is_success:
        return r
    try:
        detail = r.json().get("detail", r.text)
    except ValueError:
        detail = r.text
    raise CtlError(f"{r.request.method} {r.request.url.path}: {r.status_code} {detail}")


def _print_status(s: dict[str, Any]) -> None:
    pos = s.get("position") or {}
    metric = s.get("metric") or {}
    t = s.get("target") or {}
    norm = metric.get("normalized")
    rows = [
        ("rover", f"{s.get('id')} (team {s.get('team')}, {s.get('role')})"),
        ("link", f"{s.get('link')}  mode {s.get('mode')}  battery {s.get('battery')}"),
        ("position", f"x {pos.get('x', float('nan')):.1f} m  y {pos.get('y', float('nan')):.1f} m" if pos else "-"),
        ("command", str(s.get("command"))),
        ("target", f"v{t.get('version')}@{t.get('origin')} {t.get('kind') or 'none'}"),
        ("metric", "-" if norm is None else f"{norm:.3f} (normalized)"),
        ("peers", str(len(s.get("peers") or []))),
    ]
    K, needed, most, largest = metric.get("K"), metric.get("K_for_team"), metric.get("K_max"), metric.get("largest_team")
    if K is not None and needed is not None and needed > K:
        if most is not None and needed > most:
            rows.append(("basis", f"K {K}: a team of {s.get('team_size')} needs K {needed}, more than a message "
                                  f"carries ({most}): run it as "
                                  + (f"teams of at most {largest}" if largest is not None else "smaller teams")))
        else:
            rows.append(("basis", f"K {K}: a team of {s.get('team_size')} needs K {needed} on every rover"))
    for k, v in rows:
        print(f"{k:<9} {v}")
    for p in s.get("peers") or []:
        print(f"  {p['id']:<16} team {p.get('team')}  age {p.get('age_s')} s{'  LOST' if p.get('lost') else ''}")


def run(args: argparse.Namespace, client: httpx.Client) -> None:
    auth = {"Authorization": f"Bearer {args.token}"} if args.token else {}
    action = args.ctl
    if action == "status":
        doc = _check(client.get("/api/status")).json()
        print(json.dumps(doc, indent=1)) if args.json else _print_status(doc)
        return
    if action in ("stop", "recall", "resume"):
        doc = _check(client.post(f"/api/commands/{action}", headers=auth)).json()
        print(json.dumps(doc) if args.json else f"{action}: version {doc['version']}")
        return
    if action == "target":
        if args.op == "get":
            r = _check(client.get("/api/target", params={"format": args.format}))
            if args.out is not None:
                args.out.write_bytes(r.content)
            elif args.format == "png":
                sys.stdout.buffer.write(r.content)
            else:
                sys.stdout.write(r.text if args.format == "csv" else json.dumps(r.json()) + "\n")
            return
        if args.op == "put":
            body, ctype, params = _grid_body(args.file, args.team)
            doc = _check(client.put("/api/target", content=body, params=params,
                                    headers={**auth, "content-type": ctype})).json()
        else:
            doc = _check(client.delete("/api/target", headers=auth)).json()
        print(json.dumps(doc) if args.json else f"target {args.op}: version {doc['version']}")
        return
    if action == "obstacle":
        _obstacles(args, client, auth)
        return
    # markers
    if args.op == "list":
        doc = _check(client.get("/api/markers")).json()
        if args.json:
            print(json.dumps(doc))
        for m in [] if args.json else doc["markers"]:
            print(f"{m['id']:<24} {m['kind']}  x {m['x']:.1f}  y {m['y']:.1f}  weight {m['weight']:g}")
        return
    if args.op == "add":
        place = {"lat": args.a, "lon": args.b} if args.latlon else {"x": args.a, "y": args.b}
        marker = {"kind": args.kind, **place, "weight": args.weight, **({"id": args.id} if args.id else {})}
        doc = _check(client.post("/api/markers", json=marker, headers=auth)).json()
        print(json.dumps(doc) if args.json else doc["marker_id"])
        return
    doc = _check(client.delete(f"/api/markers/{args.id}", headers=auth)).json()
    print(json.dumps(doc) if args.json else f"removed {args.id}")


def main(args: argparse.Namespace) -> int:
    try:
        verify: ssl.SSLContext | bool = True
        if args.cacert is not None:
            try:
                verify = ssl.create_default_context(cafile=str(args.cacert))
            except (OSError, ssl.SSLError) as exc:
                raise CtlError(f"--cacert {args.cacert}: not a readable PEM certificate ({exc})", 2) from None
        with httpx.Client(base_url=args.url, timeout=args.timeout, verify=verify) as client:
            run(args, client)
    except CtlError as exc:
        print(f"rover-agent ctl: {exc}", file=sys.stderr)
        return exc.code
    except httpx.HTTPError as exc:
        print(f"rover-agent ctl: {args.url}: {exc or type(exc).__name__}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="rover-agent ctl", description=__doc__.splitlines()[0])
    add_arguments(p)
    raise SystemExit(main(p.parse_args()))
