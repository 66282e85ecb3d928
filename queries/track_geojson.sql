-- answers: A track's georegistered path (WGS84 lon/lat, in time order) as a GeoJSON Feature, with
--   its sample times, for a map or any GIS tool.
-- param: track str required  the track, as SENSOR:ID
-- param: start timestamp default=null  only samples at or after this time
-- param: end timestamp default=null  only samples before this time
-- exists: track in tracks.track_id
-- example: iu-tracks query STORE track_geojson --param track=cam1:7 --format json -o track.json
-- columns: track_id, n_points, t_start, t_end, geojson
WITH p AS (
    SELECT t, lon_deg, lat_deg
    FROM observations
    WHERE track_id = $track AND lon_deg IS NOT NULL AND lat_deg IS NOT NULL
      AND ($start IS NULL OR t >= $start)
      AND ($end IS NULL OR t < $end)
),
agg AS (
    SELECT count(*) AS n,
           min(t) AS t0,
           max(t) AS t1,
           list(ST_Point(lon_deg, lat_deg) ORDER BY t) AS pts,
           list(strftime(t, '%Y-%m-%dT%H:%M:%S.%fZ') ORDER BY t) AS times
    FROM p
)
SELECT
    $track AS track_id,
    n AS n_points,
    t0 AS t_start,
    t1 AS t_end,
    json_object(
        'type', 'Feature',
        'geometry', CAST(ST_AsGeoJSON(CASE WHEN n = 1 THEN pts[1] ELSE ST_MakeLine(pts) END) AS JSON),
        'properties', json_object(
            'track_id', $track,
            'class', (SELECT class FROM tracks WHERE track_id = $track LIMIT 1),
            'times', times
        )
    ) AS geojson
FROM agg
WHERE n > 0
