-- answers: Where did a mover pass from one sensor's view to another's that does not overlap it: the
--   track that ended, the one that started, the gap and the distance between them?
-- param: start timestamp default=null  only hand-offs ending at or after this time (ISO 8601 UTC)
-- param: end timestamp default=null  only hand-offs ending before this time
-- param: sensor str default=null  only hand-offs from or to this sensor
-- param: min_score float default=0.0  only hand-offs with at least this association score
-- example: iu-tracks query STORE handoffs --param sensor=cam1 -o handoffs.csv
-- columns: site_track_id, from_track, from_sensor, to_track, to_sensor, from_t, to_t, gap_s, distance_m, score
SELECT l.site_track_id, l.track_a AS from_track, split_part(l.track_a, ':', 1) AS from_sensor,
       l.track_b AS to_track, split_part(l.track_b, ':', 1) AS to_sensor,
       l.t_start AS from_t, l.t_end AS to_t, l.gap_s, l.distance_m, l.score
FROM site_track_links l
WHERE l.kind = 'handoff'
  AND ($start IS NULL OR l.t_start >= $start)
  AND ($end IS NULL OR l.t_start < $end)
  AND ($sensor IS NULL OR split_part(l.track_a, ':', 1) = $sensor OR split_part(l.track_b, ':', 1) = $sensor)
  AND l.score >= $min_score
ORDER BY l.t_start, l.site_track_id
