"""`visnav objects add` / `visnav objects list`: the user's objects, from their own photos."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Add ``visnav objects``."""
    objects_app = typer.Typer(
        help="The objects SLAM recognises, from your photos (an object folder).",
        no_args_is_help=True,
        rich_markup_mode=None,
    )
    app.add_typer(objects_app, name="objects")

    @objects_app.command("add")
    def add(
        name: Annotated[str, typer.Argument(help="The object's name (a new name gets the next id).")],
        photos: Annotated[
            list[Path], typer.Argument(help="Photos of the object, each cropped to it (PNG, JPEG, ...).")
        ],
        db: Annotated[
            Path, typer.Option("--db", help="The object folder (created when missing).", file_okay=False)
        ],
    ) -> None:
        """Add an object from photos of it; its centre is each photo's centre. SIFT features (with the
        generated scaled and tilted views) are built from the photos when the folder is used."""
        from visnav.datasets.objects import add_object, read_photo

        images = [read_photo(p) for p in photos]
        entry = add_object(db, name, images)
        typer.echo(f"object {entry.object_id} {entry.name}: {len(entry.photos)} photo(s) in {db}")

    @objects_app.command("list")
    def list_(
        db: Annotated[Path, typer.Option("--db", help="The object folder.", file_okay=False)],
    ) -> None:
        """The objects of a folder: id, name, photos, and the SIFT keypoints of their database entries."""
        from visnav.datasets.objects import list_objects, load_object_database

        entries = list_objects(db)
        database, _ = load_object_database(db)
        for e in entries:
            entries_of = [i for i, oid in enumerate(database.object_ids_) if int(oid) == e.object_id]
            n_kp = int(sum((database.owner_ == i).sum() for i in entries_of))
            typer.echo(f"{e.object_id:>4}  {e.name:<24} {len(e.photos):>2} photo(s)  {n_kp:>6} keypoints")
        typer.echo(f"{len(entries)} object(s) in {db}")
