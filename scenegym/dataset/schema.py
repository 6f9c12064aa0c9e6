"""The on-disk format of a scenegym dataset (DESIGN.md section 9).

A dataset directory holds::

    manifest.json                 written last (schema version, config, per-shard rows + sha256)
    frames/shard-00000.parquet    one row per frame (scene id, frame, time, ego pose, LiDAR, actors)
    maps/shard-00000.parquet      one row per map layer per scene, plus one ``structures`` row (WKB)

Frames table (zstd, fixed row groups of ``ROW_GROUP_FRAMES`` rows, rows sorted by scene then frame):

=================  ========================================  =======================================
column             arrow type                                meaning
=================  ========================================  =======================================
``scene_id``       int64                                     global scene index in the dataset
``scene_seed``     int64                                     seed the scene was generated with
``frame``          int32                                     frame index in the scene
``time_s``         float64                                   ``frame * dt`` [s]
``ego_pose``       fixed_size_list<float64, 3>               SDV ``(x, y, theta)`` world frame [m, rad]
``range_cm``       list<uint16>                              range image ``[B * Az]`` row-major [cm];
                                                             0 = no return
``intensity``      list<uint8>                               intensity image ``[B * Az]``
``actor_boxes``    list<fixed_size_list<float64, 5>>         ``[A]`` world boxes; NaN where not valid
``actor_z``        list<fixed_size_list<float64, 2>>         ``[A]`` ``(z_bottom, h)`` [m]
``actor_class``    list<int8>                                ``[A]`` index into ``actor_classes``
``actor_id``       list<int64>                               ``[A]`` stable ids
``actor_valid``    list<bool>                                ``[A]``
``actor_parked``   list<bool>                                ``[A]``
``actor_speed``    list<float64>                             ``[A]`` [m/s]; NaN where not valid
=================  ========================================  =======================================

The frames schema metadata key ``scenegym`` holds JSON with the LiDAR tables (``beam_angles`` [rad],
``azimuths`` [rad], ``sensor_offset`` [m], ``n_beams``, ``n_azimuth``, ``range_unit``,
``column_offsets_s`` (each column's firing time from the frame time [s]) and ``rings``), ``dt``,
``actor_classes`` and one record per scene (``scene_id``, ``seed``, ``scenario``, ``preset``,
``n_frames``, ``n_actors``, ``ego_index``, ``metadata``). A scene's ``metadata`` carries its traffic
lights (``scenegym.world.generate_scene``): ``lights`` (the state of each signalised arm per frame,
0 green, 1 yellow, 2 red, ``[F, S]``), ``light_arms`` (``(junction, arm)`` per column) and the stop
lines as lane strips, ``light_boxes`` ``[N, 5]`` with ``light_box_arms`` ``[N]`` (each box's
column); readers give them back with their generated dtypes (``decode_scene_metadata``), so the
BEV ``traffic_lights`` channel of a stored scene is that of the generated one.

Maps table: ``scene_id`` int64, ``layer`` string (``MAP_LAYERS`` then ``structures``), ``geometry``
binary (ISO WKB, GeoParquet 1.1 metadata under the key ``geo``, CRS unknown: a local metric frame),
and for the ``structures`` row the exact structure arrays ``structure_boxes``, ``structure_z``,
``structure_material`` (null on the other rows); its geometry is the MultiPolygon of footprints.

Nothing in a file depends on the time or the machine it was written on: the same scenes give the
same bytes.
"""

from __future__ import annotations

import io
import json
import time
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import shapely

from scenegym.geometry import box_corners
from scenegym.scene import ACTOR_CLASSES, MAP_LAYERS, MATERIALS, MapLayers, Scene, Structures

__all__ = [
    "SCHEMA_VERSION",
    "ROW_GROUP_FRAMES",
    "FRAMES_SCHEMA",
    "MAPS_SCHEMA",
    "STRUCTURES_LAYER",
    "encode_range_image",
    "decode_range_image",
    "scene_to_tables",
    "write_parquet_bytes",
    "frames_metadata",
    "decode_scene_metadata",
]

#: Version of the on-disk format; readers refuse other versions. Version 2: rolling-shutter
#: sweeps; every point's time and ring are stored as the range image's layout (a point at beam
#: ``b``, column ``a`` of frame ``f`` has ring ``rings[b]`` and time
#: ``time_s[f] + column_offsets_s[a]``), the tables in the LiDAR metadata.
#: Version 3: the maps table has the ``crosswalks`` layer (``scenegym.scene.MAP_LAYERS``).
#: Version 4: scene metadata has the traffic lights' stop lines (``light_boxes``,
#: ``light_box_arms``) beside their states (``lights``), for the BEV ``traffic_lights`` channel.
SCHEMA_VERSION = 4

#: Rows per Parquet row group in the frames table (1 s of frames): fixed so that files are
#: byte-identical whatever wrote them, small so that random access decodes little.
ROW_GROUP_FRAMES = 10

#: Name of the maps-table row that carries the static structures.
STRUCTURES_LAYER = "structures"

#: zstd level of every column (whole frames file of a 20 s urban scene at the cpu preset: 57.5 kB
#: per frame at level 3, 56.4 at 6, for 0.7 ms more per frame).
ZSTD_LEVEL = 6

_F3 = pa.list_(pa.float64(), 3)
_F5 = pa.list_(pa.float64(), 5)
_F2 = pa.list_(pa.float64(), 2)

FRAMES_SCHEMA = pa.schema(
    [
        ("scene_id", pa.int64()),
        ("scene_seed", pa.int64()),
        ("frame", pa.int32()),
        ("time_s", pa.float64()),
        ("ego_pose", _F3),
        ("range_cm", pa.list_(pa.uint16())),
        ("intensity", pa.list_(pa.uint8())),
        ("actor_boxes", pa.list_(_F5)),
        ("actor_z", pa.list_(_F2)),
        ("actor_class", pa.list_(pa.int8())),
        ("actor_id", pa.list_(pa.int64())),
        ("actor_valid", pa.list_(pa.bool_())),
        ("actor_parked", pa.list_(pa.bool_())),
        ("actor_speed", pa.list_(pa.float64())),
    ]
)

MAPS_SCHEMA = pa.schema(
    [
        ("scene_id", pa.int64()),
        ("layer", pa.string()),
        ("geometry", pa.binary()),
        ("structure_boxes", pa.list_(_F5)),
        ("structure_z", pa.list_(_F2)),
        ("structure_material", pa.list_(pa.int8())),
    ]
)

#: Leaf columns written with a dictionary, by leaf path (a top-level name does not reach a list's
#: values). Measured on a 20 s urban scene at the cpu preset, bytes per frame: intensity 31.1 kB
#: PLAIN, 25.0 kB with one; range images (too many distinct values) and the short per-frame
#: actor lists (under 1 kB per frame in all) came out smaller without.
_DICTIONARY = ("scene_id", "scene_seed", "frame", "time_s", "intensity.list.element")

#: Range images are stored BYTE_STREAM_SPLIT (Parquet 2.11; pyarrow >= 17 reads it): the high
#: bytes of neighbouring ranges repeat, so zstd packs them apart from the noisy low bytes.
_ENCODINGS = {"range_cm.list.element": "BYTE_STREAM_SPLIT"}


def encode_range_image(range_m: np.ndarray) -> np.ndarray:
    """Quantize a range image to centimetres.

    Args:
        range_m: float ``[B, Az]`` ranges [m]; 0 (or non-finite, or negative) = no return.

    Returns:
        uint16 ``[B, Az]`` [cm]; a return keeps at least 1 cm so it stays a return. Ranges above
        655.35 m saturate.
    """
    r = np.asarray(range_m, dtype=np.float64)
    hit = np.isfinite(r) & (r > 0)
    cm = np.rint(np.where(hit, r, 0.0) * 100.0)
    cm = np.clip(cm, 0, 65535)
    cm = np.where(hit & (cm < 1), 1, cm)
    return cm.astype(np.uint16)


def decode_range_image(range_cm: np.ndarray) -> np.ndarray:
    """Inverse of ``encode_range_image``: uint16 [cm] -> float32 [m] (0 = no return)."""
    return np.asarray(range_cm, dtype=np.float32) * np.float32(0.01)


def _fixed_list(values: np.ndarray, width: int) -> pa.Array:
    flat = pa.array(np.ascontiguousarray(values, dtype=np.float64).reshape(-1))
    return pa.FixedSizeListArray.from_arrays(flat, width)


def _nested(per_row: list[np.ndarray], value_type: pa.DataType, width: int | None) -> pa.Array:
    """A ``list<...>`` array from one numpy array per row (``[n_i]`` or ``[n_i, width]``)."""
    lengths = np.array([len(v) for v in per_row], dtype=np.int32)
    offsets = pa.array(np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32))
    if width is None:
        flat = np.concatenate(per_row) if per_row else np.zeros(0)
        values = pa.array(np.asarray(flat), type=value_type)
    else:
        flat = np.concatenate([v.reshape(-1, width) for v in per_row]) if per_row else np.zeros(0)
        values = _fixed_list(np.asarray(flat), width)
    return pa.ListArray.from_arrays(offsets, values)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


def _canonical_json(value: Any) -> bytes:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=_json_default).encode()


def scene_record(scene: Scene, scene_id: int) -> dict[str, Any]:
    """The per-scene entry of the frames metadata."""
    return {
        "scene_id": int(scene_id),
        "seed": int(scene.seed),
        "scenario": str(scene.scenario),
        "preset": str(scene.preset),
        "n_frames": int(scene.n_frames),
        "n_actors": int(scene.n_actors),
        "ego_index": int(scene.ego_index),
        "dt": float(scene.dt),
        # Round-trip through JSON so that what is stored is exactly what is read back.
        "metadata": json.loads(_canonical_json(scene.metadata)),
    }


#: Scene-metadata arrays restored with their generated dtype and shape: key -> (dtype, row width).
_METADATA_ARRAYS: dict[str, tuple[type, int | None]] = {
    "lights": (np.int8, None),
    "light_boxes": (np.float64, 5),
    "light_box_arms": (np.int64, None),
}


def decode_scene_metadata(metadata: dict[str, Any]) -> dict[str, Any]:
    """A stored scene's ``metadata`` (JSON) with the traffic-light entries as the generator makes
    them: ``lights`` int8 ``[F, S]``, ``light_boxes`` float64 ``[N, 5]``, ``light_box_arms``
    int64 ``[N]``, ``light_arms`` a list of ``(junction, arm)`` tuples; the rest as stored."""
    out = dict(metadata)
    for key, (dtype, width) in _METADATA_ARRAYS.items():
        if key not in out or out[key] is None:
            continue
        arr: np.ndarray = np.asarray(out[key], dtype=dtype)
        if width is not None:
            arr = arr.reshape(-1, width)
        elif key == "lights" and arr.ndim != 2:
            arr = arr.reshape(arr.shape[0] if arr.ndim else 0, -1)
        out[key] = arr
    if out.get("light_arms") is not None:
        out["light_arms"] = [(int(j), int(k)) for j, k in out["light_arms"]]
    return out


def lidar_tables(scene: Scene) -> dict[str, Any]:
    """The sensor description shared by all scenes of a shard."""
    if scene.beam_angles is None or scene.azimuths is None or scene.sensor_offset is None:
        raise ValueError(
            "scene has no sensor attached (beam_angles, azimuths and sensor_offset are required "
            "to store it)"
        )
    column_times = scene.column_times
    if column_times is None:
        column_times = np.zeros(len(scene.azimuths))
    return {
        "beam_angles": [float(a) for a in np.asarray(scene.beam_angles, dtype=np.float64)],
        "azimuths": [float(a) for a in np.asarray(scene.azimuths, dtype=np.float64)],
        "sensor_offset": [float(a) for a in np.asarray(scene.sensor_offset, dtype=np.float64)],
        "n_beams": int(len(scene.beam_angles)),
        "n_azimuth": int(len(scene.azimuths)),
        "range_unit": "cm",
        "column_offsets_s": [float(t) for t in column_times],
        "rings": list(range(len(scene.beam_angles))),
    }


def frames_metadata(lidar: dict[str, Any], records: list[dict[str, Any]]) -> dict[bytes, bytes]:
    """Schema metadata of a frames shard."""
    meta = {
        "schema_version": SCHEMA_VERSION,
        "actor_classes": list(ACTOR_CLASSES),
        "lidar": lidar,
        "scenes": records,
    }
    return {b"scenegym": _canonical_json(meta)}


def _frames_table(scene: Scene, scene_id: int, timings: dict[str, float] | None = None) -> pa.Table:
    f = scene.n_frames
    n_beams = len(scene.beam_angles) if scene.beam_angles is not None else 0
    n_az = len(scene.azimuths) if scene.azimuths is not None else 0
    ranges, intens = [], []
    t0 = time.perf_counter()
    images = [scene.range_image(frame) for frame in range(f)]
    if timings is not None:
        timings["lidar"] = timings.get("lidar", 0.0) + time.perf_counter() - t0
    for frame, (rng, inten) in enumerate(images):
        rng = np.asarray(rng)
        inten = np.asarray(inten)
        if rng.shape != (n_beams, n_az) or inten.shape != (n_beams, n_az):
            raise ValueError(
                f"scene {scene_id} frame {frame}: range image must be [B={n_beams}, Az={n_az}], "
                f"got range {rng.shape}, intensity {inten.shape}"
            )
        if inten.dtype != np.uint8:
            raise ValueError(f"scene {scene_id}: intensity must be uint8, got {inten.dtype}")
        ranges.append(encode_range_image(rng).reshape(-1))
        intens.append(inten.reshape(-1))
    ego = scene.boxes[:, scene.ego_index]
    ego_pose = np.stack([ego[:, 0], ego[:, 1], ego[:, 4]], axis=-1)
    boxes = np.where(scene.valid[..., None], scene.boxes, np.nan)
    speeds = np.where(scene.valid, scene.speeds, np.nan)
    rows = range(f)
    return pa.Table.from_arrays(
        [
            pa.array(np.full(f, scene_id, dtype=np.int64)),
            pa.array(np.full(f, int(scene.seed), dtype=np.int64)),
            pa.array(np.arange(f, dtype=np.int32)),
            pa.array(np.arange(f, dtype=np.float64) * float(scene.dt)),
            _fixed_list(ego_pose, 3),
            _nested(ranges, pa.uint16(), None),
            _nested(intens, pa.uint8(), None),
            _nested([boxes[t] for t in rows], pa.float64(), 5),
            _nested([scene.z] * f, pa.float64(), 2),
            _nested([scene.classes.astype(np.int8)] * f, pa.int8(), None),
            _nested([scene.actor_ids] * f, pa.int64(), None),
            _nested([scene.valid[t] for t in rows], pa.bool_(), None),
            _nested([scene.parked] * f, pa.bool_(), None),
            _nested([speeds[t] for t in rows], pa.float64(), None),
        ],
        schema=FRAMES_SCHEMA,
    )


def structures_footprint(structures: Structures) -> Any:
    """MultiPolygon of the structures' footprints (world frame)."""
    if len(structures) == 0:
        return shapely.MultiPolygon()
    corners = box_corners(np.asarray(structures.boxes, dtype=np.float64))
    return shapely.MultiPolygon([shapely.Polygon(c) for c in corners])


def _maps_table(scene: Scene, scene_id: int) -> pa.Table:
    names = list(MAP_LAYERS) + [STRUCTURES_LAYER]
    geoms = [scene.map.layers[name] for name in MAP_LAYERS]
    geoms.append(structures_footprint(scene.map.structures))
    wkb = [bytes(shapely.to_wkb(g, byte_order=1, flavor="iso")) for g in geoms]
    s = scene.map.structures
    n = len(names)
    null_f5 = pa.nulls(n - 1, type=pa.list_(_F5))
    boxes = pa.concat_arrays([null_f5, _nested([np.asarray(s.boxes, np.float64)], pa.float64(), 5)])
    z = pa.concat_arrays(
        [pa.nulls(n - 1, type=pa.list_(_F2)), _nested([np.asarray(s.z)], pa.float64(), 2)]
    )
    mat = pa.concat_arrays(
        [
            pa.nulls(n - 1, type=pa.list_(pa.int8())),
            _nested([np.asarray(s.material).astype(np.int8)], pa.int8(), None),
        ]
    )
    return pa.Table.from_arrays(
        [
            pa.array(np.full(n, scene_id, dtype=np.int64)),
            pa.array(names, type=pa.string()),
            pa.array(wkb, type=pa.binary()),
            boxes,
            z,
            mat,
        ],
        schema=MAPS_SCHEMA,
    )


def geo_metadata(geometries: list[Any]) -> dict[bytes, bytes]:
    """GeoParquet 1.1 metadata for the ``geometry`` column of a maps table."""
    arr = np.asarray(geometries, dtype=object)
    types = sorted({shapely.get_type_id(g) for g in arr if not shapely.is_empty(g)})
    type_names = {
        0: "Point",
        1: "LineString",
        3: "Polygon",
        4: "MultiPoint",
        5: "MultiLineString",
        6: "MultiPolygon",
        7: "GeometryCollection",
    }
    col: dict[str, Any] = {
        "encoding": "WKB",
        "geometry_types": [type_names[t] for t in types if t in type_names],
        "crs": None,
        "edges": "planar",
    }
    bounds = shapely.total_bounds(arr) if len(arr) else np.full(4, np.nan)
    if np.all(np.isfinite(bounds)):
        col["bbox"] = [float(b) for b in bounds]
    geo = {"version": "1.1.0", "primary_column": "geometry", "columns": {"geometry": col}}
    meta = {"schema_version": SCHEMA_VERSION, "map_layers": list(MAP_LAYERS)}
    meta["materials"] = list(MATERIALS)
    return {b"geo": _canonical_json(geo), b"scenegym": _canonical_json(meta)}


def scene_to_tables(
    scene: Scene, scene_id: int, timings: dict[str, float] | None = None
) -> tuple[pa.Table, pa.Table]:
    """Encode one scene as its frames rows and its maps rows (no schema metadata).

    ``timings``, if given, gets the seconds spent casting the LiDAR added under ``"lidar"``.
    """
    scene.validate()
    scene.map.validate()  # an invalid geometry is never stored
    return _frames_table(scene, scene_id, timings), _maps_table(scene, scene_id)


def _leaf_paths(schema: pa.Schema) -> list[str]:
    """Parquet leaf column paths of an arrow schema (``a``, ``b.list.element``, ...)."""

    def walk(prefix: str, t: pa.DataType) -> list[str]:
        if pa.types.is_list(t) or pa.types.is_fixed_size_list(t):
            return walk(f"{prefix}.list.element", t.value_type)
        return [prefix]

    return [leaf for f in schema for leaf in walk(f.name, f.type)]


def write_parquet_bytes(table: pa.Table, *, frames: bool) -> bytes:
    """Serialize a table deterministically (fixed row groups, zstd, no time-dependent fields)."""
    sink = io.BytesIO()
    pq.write_table(
        table,
        sink,
        row_group_size=ROW_GROUP_FRAMES if frames else 1024,
        compression="zstd",
        compression_level=ZSTD_LEVEL,
        use_dictionary=[c for c in _leaf_paths(table.schema) if c in _DICTIONARY],
        column_encoding={
            k: v for k, v in _ENCODINGS.items() if k.split(".")[0] in table.column_names
        }
        or None,
        write_statistics=True,
    )
    return sink.getvalue()


def maps_geometries(table: pa.Table) -> list[Any]:
    """Decode the WKB column of a maps table."""
    return list(shapely.from_wkb(np.asarray(table.column("geometry").to_pylist(), dtype=object)))


def decode_map(rows: pa.Table) -> MapLayers:
    """The ``MapLayers`` of one scene from its maps-table rows."""
    names = rows.column("layer").to_pylist()
    geoms = maps_geometries(rows)
    layers = {n: g for n, g in zip(names, geoms) if n != STRUCTURES_LAYER}
    if STRUCTURES_LAYER not in names:
        raise ValueError("maps table has no 'structures' row for this scene")
    k = names.index(STRUCTURES_LAYER)
    boxes = np.asarray(rows.column("structure_boxes")[k].values.flatten(), dtype=np.float64)
    z = np.asarray(rows.column("structure_z")[k].values.flatten(), dtype=np.float64)
    mat = np.asarray(rows.column("structure_material")[k].values, dtype=np.int64)
    structures = Structures(boxes.reshape(-1, 5), z.reshape(-1, 2), mat.reshape(-1))
    return MapLayers(layers=layers, structures=structures)


def read_metadata(schema: pa.Schema) -> dict[str, Any]:
    """The ``scenegym`` JSON of a shard's schema metadata."""
    raw = (schema.metadata or {}).get(b"scenegym")
    if raw is None:
        raise ValueError("not a scenegym shard (no 'scenegym' schema metadata)")
    return json.loads(raw)
