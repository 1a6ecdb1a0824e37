"""The ``saferoute`` command line (contract fixed: other tools call it).

saferoute map  --osm PATH [--bbox SOUTH,WEST,NORTH,EAST] [--gsd 0.5] [--dsm DSM.tif]
               [--dtm DTM.tif] [--building-height-default 30]
               [--population FILE.tif [--population-density]] --out MAP.tif
saferoute map  --imagery PROVIDER --bbox SOUTH,WEST,NORTH,EAST --zoom 18 [--url-template URL]
               [--satellite SAT.tif] [--cache DIR] --out MAP.tif     (key: SAFEROUTE_IMAGERY_KEY)
saferoute plan --map MAP.tif --start LAT,LON --goal LAT,LON [--altitude 50] [--speed 8]
               [--departure ISO8601] [--max-detour PCT] [--alternatives K] [--fence-buffer 20]
               [--takeoff-elevation M] [--off-nominal-buffer M]
               [--risk classes|people|blend] [--max-igrc N] [--uas-dimension-m 1]
               [--uas-max-speed-mps 23] [--ground-risk-buffer M] [--zones FILE ...]
               [--authorisation ZONE_ID ...] [--osm-zones OSM] [--clearance-m 10]
               [--lateral-m 5] --out FILE [--out FILE ...]
saferoute plan --map TILED_DIR --start LAT,LON --goal LAT,LON [--mode exact|metro]
               [--precomputed DIR] [--altitude 50] [--speed 8] [--departure ISO8601] --out FILE
saferoute tile --map MAP.tif --out TILED_DIR [--tile-px 1024] [--precompute DIR]
saferoute zones FILE [--bbox SOUTH,WEST,NORTH,EAST]
saferoute demo [--out DIR]
saferoute traffic --osm PATH [--bbox SOUTH,WEST,NORTH,EAST] --duration S --vehicles N
                  --pedestrians M --seed K --out TRACKS.csv [--step 1]
saferoute upload --mission FILE --connect URL [--fence] [--fence-buffer 20] [--baud 57600]
saferoute check --map MAP.tif --mission FILE [--departure ISO8601] [--uas-...]
                [--zones FILE ...] [--clearance-m 10] [--lateral-m 5] [--out REPORT.json]
saferoute up   [--host 127.0.0.1] [--port 8000] [--dev]       (these two come from the HTTP
saferoute keys new --tenant NAME                               service: see PLUGIN_GROUP)

Every command is in :data:`COMMANDS` (name -> function) or added by a plugin.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, replace
from datetime import datetime
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn, TypeVar

from tqdm import tqdm

from saferoute import (
    _numba,
    cityroute,
    citywide,
    export,
    mapbuild,
    mapfile,
    missionfile,
    obstacles,
    population,
    rules,
    sora,
    tiledrules,
    tiles,
    timing,
    tracks,
    traffic,
    zones,
)
from saferoute.check import check_mission, limits
from saferoute.classes import Weights
from saferoute.constraints import Constraint
from saferoute.errors import InputError, SafeRouteError
from saferoute.experiment import (
    choose_pairs,
    read_pairs,
    run_experiment,
    table_markdown,
    write_outputs,
)
from saferoute.export import intent
from saferoute.export.items import fence_items
from saferoute.fence import DEFAULT_BUFFER_M, check_buffer, corridor
from saferoute.fileio import write_json
from saferoute.frames import FrameWriter
from saferoute.geo import BBox, LatLon
from saferoute.groundrisk import DEFAULT_CELL_M
from saferoute.imagery.build import DEFAULT_MAX_CONTAMINATION, DEFAULT_ZOOM, build_from_imagery
from saferoute.imagery.fetch import Fetcher
from saferoute.imagery.grid import Box
from saferoute.imagery.providers import PROVIDERS, get_provider
from saferoute.mission import DEFAULT_ALTITUDE_M, DEFAULT_SPEED_MPS, check_speed
from saferoute.planner import Landmarks
from saferoute.replay import STRATEGIES, ReplayConfig, run_replay
from saferoute.route import Route, plan_alternatives, plan_route
from saferoute.samples import sample_extract
from saferoute.tracks import Timeline, read_tracks

if TYPE_CHECKING:
    from saferoute import transfer

T = TypeVar("T")

Run = Callable[[argparse.Namespace], int]
"""A command: its parsed arguments -> the exit code."""

DEMO_START = LatLon(60.16620, 24.93780)
"""Demo start: west of the Helsinki sample, by Kamppi."""
DEMO_GOAL = LatLon(60.17720, 24.95150)
"""Demo goal: north-east of the Helsinki sample, past the central station."""


@contextmanager
def _bar(desc: str) -> Iterator[Callable[[float, str], None]]:
    """A progress bar driven by ``(fraction, stage)`` callbacks, on stderr."""
    with tqdm(
        total=100,
        desc=desc,
        unit="%",
        file=sys.stderr,
        leave=True,
        bar_format="{desc}: {percentage:3.0f}%|{bar:30}| {postfix}",
    ) as bar:

        def update(fraction: float, stage: str) -> None:
            bar.n = round(100 * min(max(fraction, 0.0), 1.0))
            bar.set_postfix_str(stage, refresh=False)
            bar.refresh()

        yield update
        update(1.0, "done")


def _arg(parse: Callable[[str], T]) -> Callable[[str], T]:
    """An argparse type that keeps our error message (argparse hides ValueError's)."""

    def convert(text: str) -> T:
        try:
            return parse(text)
        except SafeRouteError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    convert.__name__ = parse.__name__
    return convert


def _weights(text: str | None) -> Weights:
    if not text:
        return Weights()
    try:
        pairs = dict(item.split("=", 1) for item in text.split(","))
        return Weights.from_dict({k.strip(): float(v) for k, v in pairs.items()})
    except ValueError as exc:
        if isinstance(exc, SafeRouteError):
            raise
        raise SafeRouteError(
            f"--weights must look like safe=5,neutral=20,danger=100, got {text!r}"
        ) from None


def cmd_map(
    osm: Path,
    bbox: BBox | None,
    gsd_m: float,
    out: Path,
    weights: Weights,
    population_raster: Path | None = None,
    population_density: bool = False,
    layers: Sequence[mapbuild.LayerSource] = (),
) -> mapfile.ClassMap:
    with _bar("map") as progress:
        cmap = mapbuild.build_from_file(
            osm,
            bbox=bbox,
            gsd_m=gsd_m,
            weights=weights,
            progress=progress,
            population=population_raster is None,
            layers=layers,
        )
        if population_raster is not None:
            progress(0.95, "population raster")
            cmap.layers.update(
                population.from_raster(population_raster, cmap.grid, is_density=population_density)
            )
        progress(0.98, "write COG")
        mapfile.save(cmap, out)
    h, w = cmap.grid.shape
    print(f"wrote {out} ({w} x {h} px at {gsd_m} m/px)", file=sys.stderr)
    return cmap


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/saferoute/imagery`` (``~/.cache/saferoute/imagery``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "saferoute" / "imagery"


def cmd_map_imagery(args: argparse.Namespace, weights: Weights) -> mapfile.ClassMap:
    """``saferoute map --imagery``: fetch, stitch, classify; the class map and the satellite."""
    if args.bbox is None:
        raise InputError("--imagery needs --bbox SOUTH,WEST,NORTH,EAST (the area to fetch)")
    out: Path = args.out
    satellite: Path = args.satellite or out.with_name(f"{out.stem}-satellite.tif")
    for path in (out, satellite):
        if not path.parent.is_dir():
            raise InputError(f"cannot write {path}: folder {path.parent} does not exist")
    provider = get_provider(
        args.imagery, args.url_template, args.attribution, tuple(args.crop or ())
    )
    fetcher = Fetcher(
        cache_dir=None if args.no_cache else args.cache or default_cache_dir(),
        rate_per_s=Fetcher.rate_per_s if args.rate is None else args.rate,
    )
    with _bar("map") as progress:
        result = build_from_imagery(
            provider,
            args.bbox,
            DEFAULT_ZOOM if args.zoom is None else args.zoom,
            key=os.environ.get("SAFEROUTE_IMAGERY_KEY") or None,
            fetcher=fetcher,
            scale=1 if args.scale is None else args.scale,
            gsd_m=args.gsd,
            weights=weights,
            max_contamination=(
                DEFAULT_MAX_CONTAMINATION
                if args.max_contamination is None
                else args.max_contamination / 100
            ),
            progress=progress,
        )
        progress(0.97, "write COGs")
        mapfile.save(result.cmap, out)
        if result.satellite is not None:
            mapfile.save_rgb(result.satellite, result.cmap.grid, satellite, result.cmap.meta)
    for warning in result.warnings:
        print(f"saferoute map: warning: {warning}", file=sys.stderr)
    print(f"saferoute map: {contamination_line(result.cmap.meta)}", file=sys.stderr)
    h, w = result.cmap.grid.shape
    print(
        f"wrote {out} and {satellite} ({w} x {h} px at {result.cmap.grid.gsd_m} m/px; "
        f"{fetcher.requests} requests, {fetcher.cache_hits} from the cache; "
        f"{provider.attribution})",
        file=sys.stderr,
    )
    return result.cmap


def contamination_line(meta: dict[str, object]) -> str:
    """What the classifier had to fill, per layer, from an imagery map's metadata."""
    imagery = meta["imagery"]
    assert isinstance(imagery, dict)
    parts = [
        f"{name} {100 * c['filled']:.2f} % filled ({100 * c['unplaced']:.2f} % unplaced, "
        f"{100 * c['from_other_copy']:.2f} % from another copy)"
        for name, c in imagery["contamination"].items()
    ]
    limit = 100 * float(imagery["max_contamination"])
    return f"labels, icons, logos: {'; '.join(parts)}; limit {limit:g} %"


IMAGERY_OPTIONS = (
    "zoom",
    "scale",
    "url_template",
    "attribution",
    "satellite",
    "cache",
    "no_cache",
    "rate",
    "crop",
    "max_contamination",
)


def _no_imagery_options(args: argparse.Namespace) -> None:
    given = [f"--{o.replace('_', '-')}" for o in IMAGERY_OPTIONS if getattr(args, o)]
    if given:
        raise InputError(f"{' '.join(given)}: only with --imagery, not with --osm")


def cmd_plan(
    cmap: mapfile.ClassMap,
    start: LatLon,
    goal: LatLon,
    altitude_m: float,
    speed_mps: float,
    outs: Sequence[Path],
    fence_buffer_m: float = DEFAULT_BUFFER_M,
    departure: datetime | None = None,
    max_detour_pct: float | None = None,
    alternatives: int = 1,
    utm: export.IntentOptions | None = None,
    weights: Any = None,
    constraints: Sequence[Constraint] = (),
) -> list[Route]:
    """Plan, write every file; the routes, the recommended one first (one unless
    ``alternatives`` > 1). Files holding one mission get the first; GeoJSON and KML carry
    the alternatives too, as separate features. ``constraints`` (zones, obstacle clearance,
    ...) hold for every route; the zones that apply go into the files, the blocking ones as
    ``.plan`` exclusions."""
    for out in outs:
        export.check_path(out, with_map=True)
    check_buffer(fence_buffer_m)
    utm = utm or export.IntentOptions(buffer_m=fence_buffer_m)
    with_utm = any(export.format_of(o.name) in export.UTM_FORMATS for o in outs)
    if with_utm:
        for note in intent.notes(utm):
            print(f"note: {note}", file=sys.stderr)
    if departure is None:  # "now", once, so that every file has the same
        departure = timing.now()
    rule = next((c for c in constraints if isinstance(c, zones.ZoneConstraint)), None)
    with _bar("plan") as progress:
        progress(0.05, "A*")
        if alternatives > 1:
            routes = plan_alternatives(
                cmap,
                start,
                goal,
                alternatives,
                altitude_m,
                speed_mps,
                weights=weights,
                constraints=constraints,
                departure=departure,
                max_detour_pct=max_detour_pct,
            )
        else:
            routes = [
                plan_route(
                    cmap,
                    start,
                    goal,
                    altitude_m,
                    speed_mps,
                    weights=weights,
                    constraints=constraints,
                    departure=departure,
                    max_detour_pct=max_detour_pct,
                )
            ]
        route = routes[0]
        fence = corridor(route.mission.waypoints, fence_buffer_m)
        others = [r.mission for r in routes[1:]]
        shapes: list[zones.ZoneShape] = []
        if rule is not None:
            shapes, exclusions = zones.for_files(rule, cmap, route, fence_buffer_m)
            fence += exclusions
        for i, out in enumerate(outs):
            progress(0.8 + 0.2 * i / max(len(outs), 1), f"write {out.name}")
            export.write(
                route.mission,
                out,
                cmap=cmap,
                pixel_path=route.pixel_path,
                fence=fence,
                utm=utm,
                alternatives=others,
                zones=shapes,
            )
    if with_utm:  # what the volumes assumed goes into the receipt
        sections = {**route.receipt.sections, "utm": intent.receipt_section(route.mission, utm)}
        routes[0] = replace(route, receipt=replace(route.receipt, sections=sections))
    return routes


def _zone_options(parser: argparse.ArgumentParser, planning: bool) -> None:
    """``--zones`` and what goes with it, on ``plan`` (planning) and ``check``."""
    g = parser.add_argument_group("UAS zones")
    g.add_argument(
        "--zones",
        type=Path,
        action="append",
        default=[],
        metavar="FILE",
        help="ED-269 JSON or ED-318 GeoJSON zone file; repeatable",
    )
    g.add_argument(
        "--authorisation",
        action="append",
        default=[],
        metavar="ZONE_ID",
        help="a REQ_AUTHORISATION zone you hold an authorisation for; repeatable",
    )
    g.add_argument(
        "--osm-zones",
        type=Path,
        metavar="OSM",
        help="advisory zones from this OSM extract (aerodromes, heliports, military, prisons)",
    )
    g.add_argument(
        "--heliport-buffer",
        type=float,
        default=zones.osm.HELIPORT_BUFFER_M,
        help=f"radius [m] of an advisory heliport zone (default {zones.osm.HELIPORT_BUFFER_M:g})",
    )
    if planning:
        g.add_argument(
            "--zone-margin",
            type=float,
            default=zones.DEFAULT_MARGIN_M,
            help=f"metres kept off blocking zones (default {zones.DEFAULT_MARGIN_M:g})",
        )
        g.add_argument(
            "--conditional-factor",
            type=float,
            default=zones.constraint.DEFAULT_CONDITIONAL_FACTOR,
            help="weight factor inside CONDITIONAL zones (default "
            f"{zones.constraint.DEFAULT_CONDITIONAL_FACTOR:g})",
        )
        g.add_argument(
            "--window-factor",
            type=float,
            default=zones.constraint.DEFAULT_WINDOW_FACTOR,
            help="zones are judged from departure to departure + 5 min + this x the straight "
            f"line's flight time (default {zones.constraint.DEFAULT_WINDOW_FACTOR:g})",
        )


def _zone_list(args: argparse.Namespace, bbox: BBox) -> list[zones.Zone]:
    """The zones of ``--zones`` files and ``--osm-zones``; warnings on stderr."""
    found, warnings = zones.load(args.zones, args.osm_zones, bbox, args.heliport_buffer)
    for w in warnings:
        print(f"saferoute {args.command}: warning: {w}", file=sys.stderr)
    return found


def _rule_options(args: argparse.Namespace, found: Sequence[zones.Zone]) -> rules.RuleOptions:
    """The flight rules of ``plan``'s or ``check``'s options, with the zones ``found``."""
    return rules.RuleOptions(
        clearance_m=args.clearance_m,
        lateral_m=args.lateral_m,
        zones=tuple(found),
        authorisations=frozenset(args.authorisation),
        zone_margin_m=getattr(args, "zone_margin", zones.DEFAULT_MARGIN_M),
        conditional_factor=getattr(
            args, "conditional_factor", zones.constraint.DEFAULT_CONDITIONAL_FACTOR
        ),
        window_factor=getattr(args, "window_factor", zones.constraint.DEFAULT_WINDOW_FACTOR),
        risk=getattr(args, "risk", "classes"),
        max_igrc=getattr(args, "max_igrc", None),
        uas=sora.Uas(args.uas_dimension_m, args.uas_max_speed_mps, args.uas_mass_kg),
        ground_risk_buffer_m=args.ground_risk_buffer,
        assessment_cell_m=args.assessment_cell,
    )


def cmd_upload(args: argparse.Namespace) -> transfer.UploadReport:
    from saferoute import transfer  # pymavlink: the "flying" extra

    mission = missionfile.read(args.mission)
    violations, _ = limits(mission.items)
    if violations:
        raise InputError(
            f"{args.mission.name} breaks the flight limits, not uploaded: " + "; ".join(violations)
        )
    fence = []
    if args.fence:
        fence = fence_items(mission.fence or corridor(mission.route(), args.fence_buffer))
    with _bar("upload") as progress:
        return transfer.send_mission(
            args.connect, mission.items, fence, baud=args.baud, progress=progress
        )


def cmd_check(args: argparse.Namespace) -> dict[str, Any]:
    mission = missionfile.read(args.mission)
    cmap = mapfile.load(args.map)
    found = _zone_list(args, cmap.grid.bbox())
    departure = args.departure or timing.now()
    authorised = frozenset(args.authorisation)
    opts = _rule_options(args, found)
    # the least-risk route it is compared with keeps the zones too
    zone = rules.zone_rule(opts) if found else None
    with _bar("check") as progress:
        progress(0.1, "legs")
        ground = rules.ground_risk(opts, cmap, DEFAULT_BUFFER_M, args.map.name, planning=False)
        checked = check_mission(
            cmap,
            mission,
            obstacles=rules.obstacle_rule(opts),
            ground_risk=ground,
            constraints=[zone] if zone is not None else [],
            departure=departure,
        )
        report = checked.to_dict()
        if args.zones or args.osm_zones:
            progress(0.8, "zones")
            report["zones"] = zones.legs.legs_in_zones(
                checked, found, cmap.grid, departure, authorised
            )
    if args.out is not None:
        write_json(args.out, report)
    return report


def cmd_traffic(
    osm: Path,
    bbox: BBox | None,
    duration_s: float,
    vehicles: int,
    pedestrians: int,
    seed: int,
    step_s: float,
    out: Path,
) -> traffic.TrafficRun:
    if not out.parent.is_dir():
        raise InputError(f"cannot write {out}: folder {out.parent} does not exist")
    with _bar("traffic") as progress:
        run = traffic.simulate(
            osm,
            bbox=bbox,
            duration_s=duration_s,
            vehicles=vehicles,
            pedestrians=pedestrians,
            seed=seed,
            step_s=step_s,
            progress=progress,
        )
        progress(0.96, "write")
        tracks.write_csv(run.tracks, out)
    kinds = run.tracks.kind_counts()
    n_ped = kinds.get("pedestrian", 0)
    print(
        f"wrote {out} ({len(run.tracks) - n_ped} vehicles, {n_ped} pedestrians, "
        f"{run.tracks.n_samples} samples over {duration_s:g} s)",
        file=sys.stderr,
    )
    return run


def _timeline(cmap: mapfile.ClassMap, tracks_path: Path, fps: float) -> Timeline:
    with _bar("tracks") as progress:
        tracks = read_tracks(tracks_path)
        progress(0.5, "resample")
        return Timeline.build(tracks, 1.0 / fps, grid=cmap.grid)


def cmd_replay(args: argparse.Namespace) -> dict[str, Any]:
    cfg = ReplayConfig(
        speed_mps=args.speed,
        altitude_m=args.altitude,
        fps=args.fps,
        t0_s=args.t0,
        max_detour_pct=args.max_detour,
    )
    if not args.out.parent.is_dir():
        raise InputError(f"{args.out}: folder {args.out.parent} does not exist")
    cmap = mapfile.load(args.map)
    timeline = _timeline(cmap, args.tracks, args.fps)
    landmarks = None
    if args.strategy == "dynamic":
        with _bar("landmarks") as progress:
            landmarks = Landmarks.build(cmap.weight_array(), cmap.grid.gsd_m, progress)
    writer = None
    if args.frames:
        writer = FrameWriter(
            cmap,
            args.frames,
            cfg.speed_mps,
            cfg.altitude_m,
            cfg.camera.footprint_m(cfg.altitude_m),
            cfg.danger_area_s,
        )
    with _bar(f"replay {args.strategy}") as progress:
        report = run_replay(
            cmap,
            timeline,
            args.start,
            args.goal,
            args.strategy,
            cfg,
            landmarks=landmarks,
            progress=progress,
            on_frame=writer,
        )
    if writer is not None:
        writer.close()
    write_json(args.out, report)
    return report


def cmd_experiment(args: argparse.Namespace) -> None:
    try:
        speeds = [float(v) for v in args.speeds.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"--speeds must be comma-separated m/s, got {args.speeds!r}") from None
    if not speeds:
        raise InputError("--speeds needs at least one speed in m/s, e.g. 5,8,11")
    for v in speeds:
        check_speed(v)
    cfg = ReplayConfig(fps=args.fps, t0_s=args.t0)
    cmap = mapfile.load(args.map)
    timeline = _timeline(cmap, args.tracks, args.fps)
    pairs = read_pairs(args.pairs) if args.pairs else choose_pairs(cmap, timeline)
    with _bar("landmarks") as progress:
        landmarks = Landmarks.build(cmap.weight_array(), cmap.grid.gsd_m, progress)
    with _bar("experiment") as progress:
        results = run_experiment(
            cmap,
            timeline,
            pairs,
            speeds,
            cfg,
            landmarks,
            progress=progress,
            max_detour_pct=args.max_detour,
        )
    title = args.title or args.map.stem
    written = write_outputs(results, cmap, args.out, title)
    print(table_markdown(results, title))
    print("wrote " + " ".join(str(p) for p in written), file=sys.stderr)


def _fence_buffer(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument(
        "--fence-buffer",
        type=float,
        default=DEFAULT_BUFFER_M,
        help=f"half-width [m] of {what} (default {DEFAULT_BUFFER_M:g}, 5-1000)",
    )


def _obstacle_options(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup, build: bool = False
) -> None:
    """``map``: where obstacle heights come from; ``plan``/``check``: the margins kept."""
    if build:
        parser.add_argument(
            "--dsm", type=Path, help="surface model GeoTIFF (any CRS): obstacle heights from it"
        )
        parser.add_argument(
            "--dtm", type=Path, help="terrain model GeoTIFF: heights are DSM - DTM; terrain kept"
        )
        parser.add_argument(
            "--building-height-default",
            type=float,
            default=obstacles.DEFAULT_BUILDING_HEIGHT_M,
            help="top [m] of an OSM building with no height or levels "
            f"(default {obstacles.DEFAULT_BUILDING_HEIGHT_M:g})",
        )
        return
    parser.add_argument(
        "--clearance-m",
        type=float,
        default=obstacles.DEFAULT_CLEARANCE_M,
        help=f"metres kept above obstacles (default {obstacles.DEFAULT_CLEARANCE_M:g})",
    )
    parser.add_argument(
        "--lateral-m",
        type=float,
        default=obstacles.DEFAULT_LATERAL_M,
        help="metres kept beside obstacles too tall to fly over "
        f"(default {obstacles.DEFAULT_LATERAL_M:g})",
    )


def _obstacle_source(args: argparse.Namespace) -> obstacles.ObstacleSource:
    return obstacles.ObstacleSource(args.building_height_default, args.dsm, args.dtm)


def _population_options(m: argparse.ArgumentParser) -> None:
    m.add_argument(
        "--population",
        type=Path,
        metavar="FILE.tif",
        help="population raster, people per cell (GHS-POP, WorldPop, a national grid; any "
        "CRS), resampled by area; default: estimated from the OSM extract",
    )
    m.add_argument(
        "--population-density",
        action="store_true",
        help="the --population raster holds people/km^2, not people per cell",
    )


def _ground_risk_options(p: argparse.ArgumentParser, *, planning: bool) -> None:
    g = p.add_argument_group("ground risk (SORA 2.5; docs/population.md)")
    if planning:
        g.add_argument(
            "--risk",
            choices=population.RISK_MODELS,
            default="classes",
            help="weights: the class map's (default), people exposed per metre flown, or "
            "the classes scaled by the density",
        )
        g.add_argument(
            "--max-igrc",
            type=int,
            help="plan only where the iGRC stays at most N (1-10)",
        )
    else:
        g.add_argument(
            "--departure",
            type=_arg(timing.parse_departure),
            help="take-off time, ISO 8601 with a zone (default: now); selects the hour",
        )
    u = sora.Uas()
    g.add_argument(
        "--uas-dimension-m",
        type=float,
        default=u.dimension_m,
        help=f"max characteristic dimension [m] (default {u.dimension_m:g}, a small multirotor)",
    )
    g.add_argument(
        "--uas-max-speed-mps",
        type=float,
        default=u.max_speed_mps,
        help=f"the UA's maximum speed [m/s] (default {u.max_speed_mps:g})",
    )
    g.add_argument(
        "--uas-mass-kg",
        type=float,
        default=u.mass_kg,
        help=f"take-off mass [kg], for the 250 g rule (default {u.mass_kg:g})",
    )
    g.add_argument(
        "--ground-risk-buffer",
        type=float,
        help="ground risk buffer [m] (default: the 1:1 rule, as wide as the altitude)",
    )
    g.add_argument(
        "--assessment-cell",
        type=float,
        default=DEFAULT_CELL_M,
        help=f"side of the population assessment cells [m] (default {DEFAULT_CELL_M:g})",
    )


def _parser() -> tuple[argparse.ArgumentParser, dict[str, Run]]:
    """The parser of every command, and the command table: :data:`COMMANDS` and the
    plugins'."""
    p = argparse.ArgumentParser(
        prog="saferoute", description="Risk-aware routes for small UAVs over cities."
    )
    sub = p.add_subparsers(dest="command", required=True)

    m = sub.add_parser(
        "map", help="build a class map (COG) from an OpenStreetMap extract or imagery"
    )
    src = m.add_mutually_exclusive_group(required=True)
    src.add_argument("--osm", type=Path, help=".osm.pbf, .osm XML or Overpass JSON")
    src.add_argument(
        "--imagery",
        metavar="PROVIDER",
        help=f"static-map imagery provider: {', '.join(sorted(PROVIDERS))} "
        "(API key from SAFEROUTE_IMAGERY_KEY)",
    )
    m.add_argument(
        "--bbox",
        type=_arg(BBox.parse),
        help="SOUTH,WEST,NORTH,EAST [deg]; default: the extract's extent (needed with --imagery)",
    )
    m.add_argument(
        "--gsd",
        type=float,
        help="metres per pixel (default 0.5; with --imagery: the zoom level's)",
    )
    m.add_argument("--weights", help="class weights, e.g. safe=5,neutral=20,danger=100")
    m.add_argument("--out", type=Path, required=True, help="output .tif")
    _obstacle_options(m.add_argument_group("obstacle heights (with --osm)"), build=True)
    _population_options(m)
    im = m.add_argument_group("imagery (with --imagery)")
    im.add_argument("--zoom", type=int, help="Web Mercator zoom 1..22 (default 18)")
    im.add_argument("--scale", type=int, help="static-map scale 1 or 2 (default 1)")
    im.add_argument(
        "--url-template",
        help="provider endpoint (static) or tile URL with {layer} {z} {x} {y} [{key}] (xyz)",
    )
    im.add_argument("--attribution", help="credit line kept in the map (default: the provider's)")
    im.add_argument(
        "--satellite", type=Path, help="satellite mosaic RGB COG (default: OUT-satellite.tif)"
    )
    im.add_argument(
        "--cache", type=Path, help="tile cache folder (default ~/.cache/saferoute/imagery)"
    )
    im.add_argument("--no-cache", action="store_true", help="fetch every image again")
    im.add_argument("--rate", type=float, help="at most this many requests/s (default 10)")
    im.add_argument(
        "--crop",
        action="append",
        type=_arg(Box.parse),
        metavar="CORNER:WxH",
        help="xyz: a logo or credits box in every tile, e.g. bottom-right:110x18 (repeatable)",
    )
    im.add_argument(
        "--max-contamination",
        type=float,
        metavar="PERCENT",
        help="refuse a map with more of a layer covered by labels, icons, logos (default 10)",
    )

    pl = sub.add_parser("plan", help="plan the least-risk route; prints the receipt as JSON")
    pl.add_argument("--map", type=Path, required=True)
    pl.add_argument("--start", type=_arg(LatLon.parse), required=True, help="LAT,LON [deg]")
    pl.add_argument("--goal", type=_arg(LatLon.parse), required=True, help="LAT,LON [deg]")
    pl.add_argument(
        "--altitude", type=float, default=DEFAULT_ALTITUDE_M, help="metres above take-off (<= 120)"
    )
    pl.add_argument(
        "--speed", type=float, default=DEFAULT_SPEED_MPS, help="ground speed m/s (<= 15)"
    )
    pl.add_argument(
        "--out",
        type=Path,
        action="append",
        required=True,
        help=f"output file, format by extension: {' '.join(export.FORMATS)}; repeatable",
    )
    _fence_buffer(pl, "the geofence corridor of a .plan and of the UTM volumes")
    pl.add_argument(
        "--max-detour",
        type=float,
        metavar="PCT",
        help="the least-risk route at most PCT %% longer than the straight line (0-500)",
    )
    pl.add_argument(
        "--alternatives",
        type=int,
        default=1,
        metavar="K",
        help="up to K routes on the risk-vs-length front, least risk first (1-10)",
    )
    pl.add_argument(
        "--departure",
        type=_arg(timing.parse_departure),
        help="take-off time, ISO 8601 with a zone, e.g. 2026-06-01T08:30:00Z (default: now)",
    )
    pl.add_argument(
        "--takeoff-elevation",
        type=float,
        help="take-off height [m] above the WGS84 ellipsoid (GNSS height), for the UTM files "
        ".oi.json/.fb.json (default: 0 assumed, and said so)",
    )
    pl.add_argument(
        "--off-nominal-buffer",
        type=float,
        help="also write off-nominal volumes into a .oi.json: the corridor widened to this "
        "half-width [m] (default: none)",
    )
    _zone_options(pl, planning=True)
    _ground_risk_options(pl, planning=True)
    cw = pl.add_argument_group(
        "city-wide tiled maps (a directory from `saferoute tile`; the options above except "
        "--max-detour, --alternatives, --max-igrc, --risk people|blend and the ground-risk "
        "buffer apply: zones as on a single-file map, obstacles baked into the tiles)"
    )
    cw.add_argument(
        "--mode",
        choices=citywide.MODES,
        default=None,
        help="exact: the optimum over the whole map (default); metro: a coarse corridor, then "
        "the optimum inside it (not exact; its measured gap is in the README)",
    )
    cw.add_argument("--precomputed", type=Path, help="the map's `saferoute tile --precompute` DIR")
    tl = sub.add_parser("tile", help="a class map as a tiled map for city-wide planning")
    tl.add_argument("--map", type=Path, required=True, help="class map .tif")
    tl.add_argument("--out", type=Path, required=True, help="output directory")
    tl.add_argument("--tile-px", type=int, default=tiles.TILE_PX, help="tile side (default 1024)")
    tl.add_argument(
        "--lateral-m",
        type=float,
        default=obstacles.DEFAULT_LATERAL_M,
        help="metres baked around every obstacle of the map's obstacle layer, which is "
        "impassable at any altitude on the tiled map; `plan` on it accepts --lateral-m up to "
        f"this (default {obstacles.DEFAULT_LATERAL_M:g})",
    )
    tl.add_argument(
        "--precompute",
        type=Path,
        metavar="DIR",
        help="also write the map's coarse grid and landmark table here (faster exact routes)",
    )
    _obstacle_options(pl)

    zs = sub.add_parser("zones", help="summarise an ED-269 / ED-318 zone file as JSON")
    zs.add_argument("file", type=Path, help="ED-269 JSON or ED-318 GeoJSON")
    zs.add_argument(
        "--bbox", type=_arg(BBox.parse), help="SOUTH,WEST,NORTH,EAST: also count zones inside"
    )

    up = sub.add_parser("upload", help="upload a mission to a vehicle over MAVLink and verify it")
    up.add_argument(
        "--mission", type=Path, required=True, help=" ".join(missionfile.FORMATS) + " file"
    )
    up.add_argument(
        "--connect",
        required=True,
        help="pymavlink connection: udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, /dev/tty...",
    )
    up.add_argument("--baud", type=int, default=57600, help="serial baud rate (default 57600)")
    up.add_argument(
        "--fence",
        action="store_true",
        help="also upload a geofence: the .plan's, or a corridor around the route",
    )
    _fence_buffer(up, "the corridor uploaded when the file has no fence")

    ck = sub.add_parser("check", help="check a mission file against a map, leg by leg")
    ck.add_argument("--map", type=Path, required=True)
    ck.add_argument(
        "--mission", type=Path, required=True, help=" ".join(missionfile.FORMATS) + " file"
    )
    ck.add_argument("--out", type=Path, help="also write the report as JSON")
    _zone_options(ck, planning=False)
    _ground_risk_options(ck, planning=False)
    _obstacle_options(ck)

    d = sub.add_parser("demo", help="the whole thing on the Helsinki sample")
    d.add_argument("--out", type=Path, default=Path("out/demo"))

    tr = sub.add_parser(
        "traffic", help="simulate vehicles and pedestrians with SUMO; writes tracks CSV"
    )
    tr.add_argument("--osm", type=Path, required=True, help=".osm.pbf or .osm XML")
    tr.add_argument(
        "--bbox",
        type=_arg(BBox.parse),
        help="SOUTH,WEST,NORTH,EAST [deg]; default: the extract's extent",
    )
    tr.add_argument("--duration", type=float, required=True, help="simulated seconds")
    tr.add_argument("--vehicles", type=int, required=True, help="vehicles starting in that time")
    tr.add_argument(
        "--pedestrians", type=int, required=True, help="pedestrians starting in that time"
    )
    tr.add_argument("--seed", type=int, required=True, help="random seed (same seed, same CSV)")
    tr.add_argument("--step", type=float, default=1.0, help="simulation step [s] (default 1)")
    tr.add_argument(
        "--out", type=Path, required=True, help="output CSV track_id,time_s,lat,lon,width_m,kind"
    )

    rp = sub.add_parser("replay", help="fly one replay over tracks; writes the report as JSON")
    rp.add_argument("--map", type=Path, required=True)
    rp.add_argument("--tracks", type=Path, required=True, help="tracks CSV or SUMO FCD (XML/CSV)")
    rp.add_argument("--start", type=_arg(LatLon.parse), required=True, help="LAT,LON [deg]")
    rp.add_argument("--goal", type=_arg(LatLon.parse), required=True, help="LAT,LON [deg]")
    rp.add_argument("--speed", type=float, default=DEFAULT_SPEED_MPS, help="m/s (<= 15)")
    rp.add_argument("--strategy", choices=STRATEGIES, default="dynamic")
    rp.add_argument("--altitude", type=float, default=DEFAULT_ALTITUDE_M, help="m above ground")
    rp.add_argument("--t0", type=float, help="take-off time on the tracks' clock [s]")
    rp.add_argument("--fps", type=float, default=2.0, help="simulation and planning rate")
    rp.add_argument(
        "--max-detour", type=float, metavar="PCT", help="detour budget over the whole flight [%%]"
    )
    rp.add_argument("--out", type=Path, required=True, help="REPORT.json")
    rp.add_argument("--frames", type=Path, help="folder for PNG frames and replay.gif")

    ex = sub.add_parser("experiment", help="the paper's experiment: pairs x speeds x strategies")
    ex.add_argument("--map", type=Path, required=True)
    ex.add_argument("--tracks", type=Path, required=True)
    ex.add_argument("--pairs", type=Path, help="CSV start_lat,start_lon,goal_lat,goal_lon")
    ex.add_argument("--speeds", default="5,8,11", help="comma-separated m/s")
    ex.add_argument("--t0", type=float, help="take-off time on the tracks' clock [s]")
    ex.add_argument("--fps", type=float, default=2.0)
    ex.add_argument(
        "--max-detour",
        type=float,
        metavar="PCT",
        help="also fly dynamic+budget: the dynamic strategy within this detour budget [%%]",
    )
    ex.add_argument("--title", help="name of the area in tables and plots (default: map file name)")
    ex.add_argument("--out", type=Path, required=True, help="output folder")

    return p, {**COMMANDS, **_plugins(sub)}


def _run_map(args: argparse.Namespace) -> int:
    if args.imagery:
        if args.dsm or args.dtm:
            raise InputError("--dsm/--dtm: only with --osm, not with --imagery")
        if args.population:
            raise InputError("--population: only with --osm (imagery maps have none yet)")
        cmd_map_imagery(args, _weights(args.weights))
    else:
        _no_imagery_options(args)
        gsd = 0.5 if args.gsd is None else args.gsd
        cmd_map(
            args.osm,
            args.bbox,
            gsd,
            args.out,
            _weights(args.weights),
            args.population,
            args.population_density,
            layers=[_obstacle_source(args)],
        )
    return 0


def _run_plan(args: argparse.Namespace) -> int:
    if tiles.is_tiled(args.map):
        return _run_plan_city(args)
    if args.mode is not None or args.precomputed is not None:
        raise InputError(
            f"--mode and --precomputed are for tiled maps; {args.map} is a single-file map "
            "(make a tiled one with `saferoute tile`)"
        )
    _numba.start()  # while the map's tiles are decoded
    cmap = mapfile.load(args.map)
    departure = args.departure or timing.now()  # "now", once, for the rules and the files
    found = _zone_list(args, cmap.grid.bbox())
    flight = rules.for_flight(
        _rule_options(args, found),
        cmap,
        args.altitude,
        departure,
        args.fence_buffer,
        args.map.name,
    )
    routes = cmd_plan(
        cmap,
        args.start,
        args.goal,
        args.altitude,
        args.speed,
        args.out,
        args.fence_buffer,
        departure,
        args.max_detour,
        args.alternatives,
        export.IntentOptions(
            buffer_m=args.fence_buffer,
            takeoff_elevation_m=args.takeoff_elevation,
            off_nominal_buffer_m=args.off_nominal_buffer,
        ),
        weights=flight.weights,
        constraints=flight.constraints,
    )
    receipts = [r.receipt.to_dict() for r in routes]
    print(json.dumps(receipts[0] if args.alternatives <= 1 else receipts, indent=2))
    return 0


_CITY_UNSUPPORTED = (
    "max_detour",
    "max_igrc",
    "off_nominal_buffer",
    "takeoff_elevation",
)


def _run_plan_city(args: argparse.Namespace) -> int:
    given = [n for n in _CITY_UNSUPPORTED if getattr(args, n, None) not in (None, [], ())]
    if args.alternatives != 1:
        given.append("alternatives")
    if args.risk != "classes":
        given.append("risk")
    if args.ground_risk_buffer is not None:
        given.append("ground_risk_buffer")
    if given:
        names = ", ".join("--" + n.replace("_", "-") for n in given)
        raise InputError(
            f"{names}: not applied to tiled maps yet; a tiled map takes --start, --goal, "
            "--mode, --precomputed, --altitude, --speed, --departure, the zone options and "
            "--out"
        )
    tmap = tiles.open_dir(args.map)
    kept = tiledrules.check_flight(tmap.index.meta, args.altitude, args.clearance_m, args.lateral_m)
    rule = rules.zone_rule(_rule_options(args, _zone_list(args, tmap.grid.bbox())))
    pre = citywide.load_precomputed(tmap, args.precomputed) if args.precomputed else None
    for out in args.out:
        export.check_path(out, with_map=False)
    with _bar(f"plan {args.mode or 'exact'}") as progress:
        done = cityroute.plan(
            tmap,
            args.start,
            args.goal,
            args.altitude,
            args.speed,
            args.mode or "exact",
            pre,
            args.departure,
            progress,
            sections={"obstacles": kept},
            zones=rule,
        )
        fence = corridor(done.mission.waypoints, args.fence_buffer)
        shapes: list[zones.ZoneShape] = []
        if done.zones is not None:
            route = Route(done.mission, done.receipt, done.route.path, done.waypoint_pixels)
            on = (tmap.grid, done.zones.applied)
            shapes, exclusions = zones.for_files(
                done.zones.rule, None, route, args.fence_buffer, on
            )
            fence += exclusions
        for out in args.out:
            export.write(done.mission, out, fence=fence, zones=shapes)
    print(json.dumps(done.receipt.to_dict(), indent=2))
    return 0


def _run_tile(args: argparse.Namespace) -> int:
    cmap = mapfile.load(args.map)
    dropped = sorted(n for n in cmap.layers if n != "obstacles")
    if cmap.layers:  # the obstacles baked in (every one impassable), the others not tiled
        cmap = tiledrules.bake_obstacles(cmap, args.lateral_m)
    tiles.save(cmap, args.out, args.tile_px)
    if args.precompute is not None:
        tmap = tiles.open_dir(args.out)
        with _bar("precompute") as progress:
            citywide.precompute(tmap, args.precompute, progress=progress)
    baked = cmap.meta.get(tiledrules.META_KEY)
    print(
        json.dumps(
            {
                "tiled_map": str(args.out),
                "precomputed": str(args.precompute),
                "obstacles_baked": baked,
                "layers_not_tiled": dropped,
            }
        )
    )
    return 0


def _run_zones(args: argparse.Namespace) -> int:
    found = zones.read_file(args.file)
    print(json.dumps(zones.summary(found, timing.now(), args.bbox), indent=2))
    return 0


def _run_upload(args: argparse.Namespace) -> int:
    print(json.dumps(asdict(cmd_upload(args)), indent=2))
    return 0


def _run_check(args: argparse.Namespace) -> int:
    print(json.dumps(cmd_check(args), indent=2))
    return 0


def _run_demo(args: argparse.Namespace) -> int:
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    sample = sample_extract("helsinki")
    layers = [obstacles.ObstacleSource()]
    cmap = cmd_map(sample, None, 0.5, out / "helsinki.tif", Weights(), layers=layers)
    files = [out / f"route{ext}" for ext in export.FORMATS]
    departure = timing.now()
    flight = rules.for_flight(rules.RuleOptions(), cmap, DEFAULT_ALTITUDE_M, departure)
    (route,) = cmd_plan(
        cmap,
        DEMO_START,
        DEMO_GOAL,
        DEFAULT_ALTITUDE_M,
        DEFAULT_SPEED_MPS,
        files,
        departure=departure,
        weights=flight.weights,
        constraints=flight.constraints,
    )
    receipt = route.receipt.to_dict()
    write_json(out / "receipt.json", receipt)
    print(json.dumps(receipt, indent=2))
    print(
        f"demo files in {out}/: helsinki.tif helsinki.layers.tif "
        + " ".join(f.name for f in files)
        + " receipt.json",
        file=sys.stderr,
    )
    return 0


def _run_traffic(args: argparse.Namespace) -> int:
    run = cmd_traffic(
        args.osm,
        args.bbox,
        args.duration,
        args.vehicles,
        args.pedestrians,
        args.seed,
        args.step,
        args.out,
    )
    print(json.dumps(run.summary(), indent=2))
    return 0


def _run_replay(args: argparse.Namespace) -> int:
    report = cmd_replay(args)
    print(json.dumps({k: v for k, v in report.items() if k not in ("path", "settings")}, indent=2))
    return 0


def _run_experiment(args: argparse.Namespace) -> int:
    cmd_experiment(args)
    return 0


COMMANDS: dict[str, Run] = {
    "map": _run_map,
    "plan": _run_plan,
    "tile": _run_tile,
    "upload": _run_upload,
    "check": _run_check,
    "zones": _run_zones,
    "demo": _run_demo,
    "traffic": _run_traffic,
    "replay": _run_replay,
    "experiment": _run_experiment,
}
"""The library's commands (each has its sub-parser in :func:`_parser`)."""

PLUGIN_GROUP = "saferoute.commands"
"""Entry-point group of the commands other packages add (the HTTP service adds ``up`` and
``keys``), so that the library knows none of them. An entry point ``NAME = module:function``
names a function that takes the sub-parsers, adds the parser of command ``NAME`` and returns
the command's :data:`Run`."""

Subparsers = argparse._SubParsersAction  # argparse has no public name for it


def _plugins(sub: Subparsers[argparse.ArgumentParser]) -> dict[str, Run]:
    found: dict[str, Run] = {}
    for ep in entry_points(group=PLUGIN_GROUP):
        if ep.name not in COMMANDS and ep.name not in found:  # a package installed twice
            found[ep.name] = ep.load()(sub)
    return found


def main(argv: Sequence[str] | None = None) -> int:
    parser, commands = _parser()
    args = parser.parse_args(argv)
    try:
        return commands[args.command](args)
    except (SafeRouteError, OSError) as exc:
        print(f"saferoute {args.command}: error: {exc}", file=sys.stderr)
        return 2


def run() -> NoReturn:
    """The ``saferoute`` command: :func:`main`, then the process ends without the interpreter's
    teardown (numba's compiled code and LLVM's objects freed one by one: ~0.25 s of a one-shot
    command). Every file is closed by then; the standard streams are flushed here."""
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    run()
