"""Embedded default data, so the default scene works offline.

* :data:`ISS_TLE`: a three-line element set of the ISS (epoch 2025-01-26 05:36:41 UTC). It passes
  over the default site, culminating near 70° elevation around 2025-01-28 11:40 UTC.
* :data:`DEFAULT_SITE`: the default radar site, geodetic WGS84 latitude and longitude in degrees
  and height above the ellipsoid in metres.
"""

ISS_TLE = """\
ISS (ZARYA)
1 25544U 98067A   25026.23381182  .00024447  00000+0  42619-3 0  9998
2 25544  51.6395 290.1622 0002159 133.7357  10.9595 15.50580823493146
"""

#: (latitude_deg, longitude_deg, height_m) of the default radar site.
DEFAULT_SITE = (40.39, 116.69, 100.0)

#: A UTC time shortly before the default pass; searching for a pass from here finds it.
DEFAULT_SEARCH_START_UTC = "2025-01-28T11:00:00Z"

__all__ = ["ISS_TLE", "DEFAULT_SITE", "DEFAULT_SEARCH_START_UTC"]
