-- answers: Which tracks met a given track (MEET events), when, for how long and how close?
-- param: track str required  the track, as SENSOR:ID
-- exists: track in tracks.track_id
-- param: start timestamp default=null  only meetings ending at or after this time
-- param: end timestamp default=null  only meetings starting before this time
-- example: iu-tracks query STORE who_met --param track=cam1:7
-- columns: other_track, t_start, t_end, duration_s, min_distance_m, object, event_id
SELECT
    CASE WHEN track_a = $track THEN track_b ELSE track_a END AS other_track,
    t_start,
    t_end,
    (epoch_us(t_end) - epoch_us(t_start)) / 1e6 AS duration_s,
    CAST(coalesce(attrs ->> 'd_min_m', attrs ->> 'min_distance_m') AS DOUBLE) AS min_distance_m,  -- the engine's key, then the older name
    object,
    event_id
FROM events
WHERE type = 'MEET'
  AND (track_a = $track OR track_b = $track)
  AND ($start IS NULL OR t_end >= $start)
  AND ($end IS NULL OR t_start < $end)
ORDER BY t_start, other_track
