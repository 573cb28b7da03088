"""`visnav map import`: an OpenStreetMap extract to a rough-map GeoJSON (paper 000-1's rough map)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def parse_latlon(text: str | None, flag: str = "--origin") -> tuple[float, float] | None:
    """``"LAT,LON"`` -> ``(lat, lon)`` degrees; a malformed value is a one-line error naming ``flag``."""
    from visnav.errors import ConfigError

    if text is None:
        return None
    parts = text.split(",")
    try:
        lat, lon = (float(p) for p in parts)
    except ValueError:
        raise ConfigError(f"{flag} ({text!r}) must be LAT,LON in degrees, e.g. 49.0112,8.4229") from None
    if not (abs(lat) <= 90 and abs(lon) <= 180):
        raise ConfigError(f"{flag} ({text!r}): latitude must be in [-90, 90], longitude in [-180, 180]")
    return lat, lon


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Add ``visnav map`` (sub-commands: ``import``)."""
    map_app = typer.Typer(
        help="Rough maps: import OpenStreetMap building outlines and streets.",
        no_args_is_help=True,
        rich_markup_mode=None,
    )
    app.add_typer(map_app, name="map")

    @map_app.command("import")
    def import_osm(
        osm: Annotated[Path, typer.Option("--osm", help="OpenStreetMap XML extract (.osm).")],
        out: Annotated[Path, typer.Option("--out", help="Rough map to write (.geojson).", dir_okay=False)],
        origin: Annotated[
            str | None,
            typer.Option(
                "--origin", help="LAT,LON of the local frame's origin (default: the extract's centre)."
            ),
        ] = None,
        sigma_position: Annotated[
            float, typer.Option("--sigma-position", min=0.0, help="Std of each building's position, m.")
        ] = 1.5,
        sigma_vertex: Annotated[
            float, typer.Option("--sigma-vertex", min=0.0, help="Std of each outline vertex, m.")
        ] = 0.5,
        default_height: Annotated[
            float, typer.Option("--default-height", min=0.1, help="Height of untagged buildings, m.")
        ] = 9.0,
        plot: Annotated[
            Path | None,
            typer.Option("--plot", help="Also draw the map (PNG, with the attribution).", dir_okay=False),
        ] = None,
        overwrite: Annotated[
            bool, typer.Option("--overwrite", help="Replace an existing --out file.")
        ] = False,
    ) -> None:
        """Buildings (ways and multipolygons) and drivable streets of an OSM extract, in local metres."""
        from visnav.commands.common import print_summary
        from visnav.errors import ConfigError, require_file
        from visnav.maps.osm import OsmImportOptions, read_osm
        from visnav.maps.rough_map import write_geojson

        latlon = parse_latlon(origin)
        require_file(osm, "OpenStreetMap extract", "--osm")
        for flag, path in (("--out", out), ("--plot", plot)):
            if path is None:
                continue
            if path.is_dir():
                raise ConfigError(f"{flag} ({path}) is a directory; give a file name")
            if path.exists() and not overwrite:
                raise ConfigError(f"{flag} ({path}) exists; add --overwrite to replace it")
            if not path.parent.is_dir():
                raise ConfigError(f"{flag} ({path}): folder {path.parent} does not exist")
        opts = OsmImportOptions(
            sigma_position_m=sigma_position, sigma_vertex_m=sigma_vertex, default_height_m=default_height
        )
        rough = read_osm(osm, origin_latlon=latlon, options=opts)
        write_geojson(out, rough)
        if plot is not None:
            from visnav.pipelines.city import plot_map

            plot_map(plot, rough, title=f"{rough.name}: {len(rough.buildings)} buildings")
        street_km = sum(s.length_m for s in rough.streets) / 1000.0
        x0, y0, x1, y1 = rough.bounds()
        print_summary(
            out.parent,
            {
                "map": str(out),
                "buildings": len(rough.buildings),
                "walls": len(rough.walls),
                "skipped outlines": len(rough.metadata.get("skipped", [])),
                "drivable streets": len(rough.streets),
                "street length [km]": street_km,
                "extent [m]": f"{x1 - x0:.0f} x {y1 - y0:.0f}",
                "origin lat,lon": f"{rough.origin_lonlat[1]:.7f},{rough.origin_lonlat[0]:.7f}"
                if rough.origin_lonlat
                else "",
                "attribution": rough.attribution,
            },
        )
