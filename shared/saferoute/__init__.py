"""saferoute: risk-aware routes for small UAVs flying low over cities.

The domain library: pure and typed, no Redis, no HTTP and no imports of the service. Concept
modules:

- :mod:`saferoute.geo` -- bounding boxes, the local metric grid, pixel <-> GPS;
- :mod:`saferoute.classes` -- ground classes and their weights;
- :mod:`saferoute.osm` -- reading OpenStreetMap data into features;
- :mod:`saferoute.overpass` -- fetching the OSM data of a bbox from an Overpass API endpoint;
- :mod:`saferoute.imagery` -- class maps from a static-map imagery provider;
- :mod:`saferoute.mapbuild` -- rasterizing features into a class map;
- :mod:`saferoute.mapfile` -- the class map and its Cloud-Optimized GeoTIFF file;
- :mod:`saferoute.planner` -- optimal A* on the 8-connected grid;
- :mod:`saferoute.lines` -- exact line integrals over the raster; pixel path -> few waypoints
  without adding risk;
- :mod:`saferoute.constraints` -- the rules a route keeps besides the least risk (zones,
  obstacles, ...), applied through one interface;
- :mod:`saferoute.zones` -- UAS geographical zones (ED-269, ED-318, advisory from OSM) read,
  judged per flight and kept as a constraint;
- :mod:`saferoute.route` -- from a class map and two GPS points to a mission;
- :mod:`saferoute.timing` -- when a mission flies: departure, the time at each waypoint;
- :mod:`saferoute.receipt` -- the risk receipt (route vs straight line);
- :mod:`saferoute.mission` -- the mission handed to a ground-control station;
- :mod:`saferoute.fence` -- geofence polygons and the corridor around a route;
- :mod:`saferoute.export` -- GeoJSON, KML, .waypoints, .plan and PNG writers;
- :mod:`saferoute.missionfile` -- reading those mission files back;
- :mod:`saferoute.check` -- checking a mission against the map, leg by leg;
- :mod:`saferoute.transfer` -- the MAVLink mission protocol: upload, read back, compare;
- :mod:`saferoute.tracks` -- moving-object tracks: readers, the data model, the timeline;
- :mod:`saferoute.traffic` -- simulated city traffic with SUMO;
- :mod:`saferoute.dynamic`, :mod:`saferoute.replan`, :mod:`saferoute.camera`,
  :mod:`saferoute.replay`, :mod:`saferoute.metrics`, :mod:`saferoute.frames`,
  :mod:`saferoute.experiment` -- replaying flights over traffic (the paper's sections 3-5);
- :mod:`saferoute.errors` -- the domain exceptions; :mod:`saferoute.fileio` -- atomic files;
- :mod:`saferoute.samples`, :mod:`saferoute.synthetic` -- real sample extracts and synthetic
  rasters for examples, tests and benchmarks;
- :mod:`saferoute.cli` -- the ``saferoute`` command line.
"""

__version__ = "0.1.0"
