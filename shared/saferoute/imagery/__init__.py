"""Class maps from a static-map imagery provider, the paper's way (its weight map).

- :mod:`~saferoute.imagery.providers` -- the built-in provider table and its layer styles;
- :mod:`~saferoute.imagery.grid` -- Web Mercator pixels and the grid of image centres;
- :mod:`~saferoute.imagery.fetch` -- HTTP with retries, backoff, a rate limit and a disk cache;
- :mod:`~saferoute.imagery.stitch` -- normalized cross-correlation mosaics;
- :mod:`~saferoute.imagery.classify` -- styled layers -> ground classes by colour;
- :mod:`~saferoute.imagery.build` -- all of it: bbox -> class map + satellite mosaic.
"""
