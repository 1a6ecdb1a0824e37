"""saferoute: risk-aware routes for small UAVs flying low over cities.

The domain library: pure and typed, no Redis and no HTTP. Concept modules:

- :mod:`saferoute.geo` -- bounding boxes, the local metric grid, pixel <-> GPS;
- :mod:`saferoute.classes` -- ground classes and their weights;
- :mod:`saferoute.osm` -- reading OpenStreetMap data into features;
- :mod:`saferoute.mapbuild` -- rasterizing features into a class map;
- :mod:`saferoute.mapfile` -- the class map and its Cloud-Optimized GeoTIFF file;
- :mod:`saferoute.planner` -- optimal A* on the 8-connected grid;
- :mod:`saferoute.waypoints` -- pixel path -> few waypoints without adding risk;
- :mod:`saferoute.receipt` -- the risk receipt (route vs straight line);
- :mod:`saferoute.mission` -- the mission handed to a ground-control station;
- :mod:`saferoute.export` -- GeoJSON, KML, .waypoints, .plan and PNG writers.
"""

__version__ = "0.1.0"
