"""The field's map over HTTP: what there is (``GET /api/map``), the image, and the tiles.

The files are the ones the rover's config names (``map_image``, ``map_tiles``), checked when
the config was loaded and opened once here. No part of a request becomes a path: the image
route serves that one file and the tile route takes three integers, so nothing else on the
rover can be read through these routes. A tile the archive does not hold answers 404, as
does a map that is not configured.
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Path, Response
from fastapi.responses import FileResponse
from pydantic import BaseModel

from .. import maps
from ..config import RoverConfig

TILE_CACHE = "public, max-age=3600"
NOT_FOUND: dict[int | str, dict[str, Any]] = {404: {"description": "no such map, or a tile the archive does not hold"}}


class MapImageOut(BaseModel):
    url: str
    media_type: str
    width: int
    height: int
    bytes: int


class MapTilesOut(BaseModel):
    url: str
    kind: str
    format: str
    minzoom: int
    maxzoom: int
    bounds: list[float] | None
    attribution: str | None


class MapOut(BaseModel):
    """The maps this rover serves; the image spans the field's corners exactly."""

    image: MapImageOut | None
    tiles: MapTilesOut | None


def router(config: RoverConfig) -> APIRouter:
    """The map routes for a rover whose config is ``config`` (files opened now, once)."""
    image_path = config.map_image
    tiles_path = config.map_tiles
    try:
        image = maps.read_image(image_path) if image_path else None
    except ValueError as exc:
        raise ValueError(f"map_image: {exc}") from None
    try:
        tiles = maps.open_tiles(tiles_path) if tiles_path else None
    except ValueError as exc:
        raise ValueError(f"map_tiles: {exc}") from None

    info = MapOut(
        image=MapImageOut(url="/api/map/image", media_type=image.media_type, width=image.width,
                          height=image.height, bytes=image.size) if image else None,
        tiles=MapTilesOut(url="/api/map/tiles/{z}/{x}/{y}", **tiles.describe()) if tiles else None,
    )
    r = APIRouter(tags=["map"])

    @r.get("/api/map", response_model=MapOut)
    async def map_info() -> MapOut:
        """Which maps this rover serves (an image of the field, a tile archive, neither)."""
        return info

    @r.get("/api/map/image", response_class=FileResponse, responses=NOT_FOUND)
    async def map_image() -> FileResponse:
        """The field's map image (PNG or JPEG); its edges are the field's corners."""
        if image is None:
            raise HTTPException(404, "no map image configured (map_image)")
        if not image.path.is_file():
            raise HTTPException(404, "the configured map image is gone")
        return FileResponse(image.path, media_type=image.media_type)

    @r.get("/api/map/tiles/{z}/{x}/{y}", responses={200: {"content": {"image/png": {}}}, **NOT_FOUND})
    async def map_tile(
        z: Annotated[int, Path(ge=0, le=maps.MAX_ZOOM)],
        x: Annotated[int, Path(ge=0, lt=1 << maps.MAX_ZOOM)],
        y: Annotated[int, Path(ge=0, lt=1 << maps.MAX_ZOOM, description="XYZ scheme: row 0 in the north")],
    ) -> Response:
        """One map tile, XYZ scheme as web maps use it; 404 when the archive does not hold it."""
        if tiles is None:
            raise HTTPException(404, "no tile archive configured (map_tiles)")
        data = await asyncio.to_thread(tiles.tile, z, x, y)
        if data is None:
            raise HTTPException(404, f"tile {z}/{x}/{y} is not in the archive")
        headers = {"Cache-Control": TILE_CACHE}
        if tiles.content_encoding:
            headers["Content-Encoding"] = tiles.content_encoding
        return Response(data, media_type=tiles.media_type, headers=headers)

    return r
