-- answers: Where and when was each track first and last seen (LVCS metres and WGS84)?
-- param: sensor str default=null  only tracks of this sensor
-- param: class str default=null  only tracks of this class
-- param: track str default=null  only this track (SENSOR:ID)
-- param: min_obs int default=1  only tracks with at least this many observations
-- example: iu-tracks query STORE first_last_sighting --param class=vehicle -o sightings.csv
-- columns: track_id, sensor, class, first_t, first_x_m, first_y_m, first_lat_deg, first_lon_deg, last_t, last_x_m, last_y_m, last_lat_deg, last_lon_deg, n_obs, duration_s
WITH sel AS (
    SELECT track_id, class FROM tracks
    WHERE ($sensor IS NULL OR sensor = $sensor)
      AND ($class IS NULL OR class = $class)
      AND ($track IS NULL OR track_id = $track)
),
o AS (  -- the sensor and track filters on the observations too: fewer rows to join
    SELECT track_id, sensor, t, x_m, y_m, lat_deg, lon_deg
    FROM observations
    WHERE ($sensor IS NULL OR sensor = $sensor)
      AND ($track IS NULL OR track_id = $track)
)
SELECT
    o.track_id,
    any_value(o.sensor) AS sensor,
    any_value(sel.class) AS class,
    min(o.t) AS first_t,
    arg_min(o.x_m, o.t) AS first_x_m,
    arg_min(o.y_m, o.t) AS first_y_m,
    arg_min(o.lat_deg, o.t) AS first_lat_deg,
    arg_min(o.lon_deg, o.t) AS first_lon_deg,
    max(o.t) AS last_t,
    arg_max(o.x_m, o.t) AS last_x_m,
    arg_max(o.y_m, o.t) AS last_y_m,
    arg_max(o.lat_deg, o.t) AS last_lat_deg,
    arg_max(o.lon_deg, o.t) AS last_lon_deg,
    count(*) AS n_obs,
    (epoch_us(max(o.t)) - epoch_us(min(o.t))) / 1e6 AS duration_s
FROM o
JOIN sel ON sel.track_id = o.track_id
GROUP BY o.track_id
HAVING count(*) >= $min_obs
ORDER BY first_t, o.track_id
