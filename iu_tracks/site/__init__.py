"""Site objects: named areas, lines and points of the site, in LVCS metres and WGS84."""
