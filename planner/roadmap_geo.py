"""A roadmap's coordinates in both frames, each converted at its first read.

A roadmap file gives each node either as WGS84 lat/lon or as east/north metres of the local ENU
frame. The other frame comes from :mod:`planner.geo` (pymap3d), whose import alone costs ~45 ms
of a command's start-up (it pulls in dateutil and numpy.ma): more than a small ``plan`` needs
in all. A plan needs neither frame when every edge gives its ``stages`` (the meta-game runs on
stage counts), so the conversion waits until someone reads the coordinates:

- ``Roadmap.lat`` / ``lon``: NaN for nodes given in east/north, converted at the first read;
- ``Roadmap.east`` / ``north`` and ``length``: NaN for nodes given in lat/lon (and the edges at
  them), converted at the first read.

:class:`Completed` is a dataclass field whose default is a data descriptor: ``__init__`` sets
it through :meth:`Completed.__set__`, and reading it on the class raises AttributeError, so
the field has no default. The arrays stay read-only; a completed array is checked only once.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Completed", "fill_geodetic", "fill_local"]


class Completed:
    """A float array field whose NaN entries ``fill(roadmap)`` completes at the first read."""

    def __init__(self, fill):
        self.fill = fill

    def __set_name__(self, owner, name):
        self.slot = "_" + name

    def __get__(self, obj, owner=None):
        if obj is None:
            raise AttributeError(self.slot[1:])
        d = obj.__dict__
        value = d[self.slot]
        if not d.get(self.slot + "_ok"):
            if np.isnan(value).any():
                self.fill(obj)
                value = d[self.slot]
            d[self.slot + "_ok"] = True
        return value

    def __set__(self, obj, value):
        value = np.asarray(value, dtype=float)
        if value.flags.writeable:
            value = value.copy()
            value.flags.writeable = False
        obj.__dict__[self.slot] = value
        obj.__dict__.pop(self.slot + "_ok", None)


def _store(rm, **arrays) -> None:
    for name, a in arrays.items():
        a.flags.writeable = False
        rm.__dict__["_" + name] = a


def fill_geodetic(rm) -> None:
    """lat/lon of the nodes given in east/north (:func:`planner.geo.local_to_geodetic`)."""
    from .geo import local_to_geodetic

    d = rm.__dict__
    lat, lon = d["_lat"].copy(), d["_lon"].copy()
    todo = np.isnan(lat) | np.isnan(lon)
    lat[todo], lon[todo] = local_to_geodetic(rm.east[todo], rm.north[todo], rm.alt[todo],
                                             rm.origin)
    _store(rm, lat=lat, lon=lon)


def fill_local(rm) -> None:
    """east/north of the nodes given in lat/lon (:func:`planner.geo.geodetic_to_local`) and the
    lengths of the edges at them (straight lines in (east, north, up), as the parser measures)."""
    from .geo import geodetic_to_local

    d = rm.__dict__
    east, north = d["_east"].copy(), d["_north"].copy()
    todo = np.isnan(east) | np.isnan(north)
    if todo.any():
        east[todo], north[todo] = geodetic_to_local(rm.lat[todo], rm.lon[todo], rm.alt[todo],
                                                    rm.origin)
    length = d["_length"].copy()
    bad = np.isnan(length)
    if bad.any():
        t, h = rm.tail[bad], rm.head[bad]
        length[bad] = np.sqrt((east[h] - east[t]) ** 2 + (north[h] - north[t]) ** 2
                              + (rm.up[h] - rm.up[t]) ** 2)
    _store(rm, east=east, north=north, length=length)
    for name in ("_east", "_north", "_length"):
        d[name + "_ok"] = True
