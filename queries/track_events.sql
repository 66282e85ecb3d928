-- answers: Every event a given track took part in, in time order (its timeline).
-- param: track str required  the track, as SENSOR:ID
-- exists: track in tracks.track_id
-- param: start timestamp default=null  only events ending at or after this time
-- param: end timestamp default=null  only events starting before this time
-- example: iu-tracks query STORE track_events --param track=cam1:7
-- columns: t_start, t_end, type, role, other_tracks, object, attrs, event_id
SELECT
    t_start,
    t_end,
    type,
    CASE WHEN track_a = $track THEN 'a' WHEN track_b = $track THEN 'b' ELSE 'member' END AS role,
    list_sort(list_distinct(list_filter(
        list_concat(coalesce(members, []), [track_a, track_b]),
        x -> x IS NOT NULL AND x <> $track
    ))) AS other_tracks,
    object,
    attrs,
    event_id
FROM events
WHERE (track_a = $track OR track_b = $track OR list_contains(members, $track))
  AND ($start IS NULL OR t_end >= $start)
  AND ($end IS NULL OR t_start < $end)
ORDER BY t_start, type, event_id
