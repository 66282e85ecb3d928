-- answers: The image chips of an event's actors: for each actor, the chips nearest the middle of
--   the event (within its interval widened by a margin), with the encoded image.
-- param: event_id str required  the event (events.event_id)
-- param: per_track int default=1  chips per actor, nearest the event's middle first
-- param: margin_s float default=2.0  also take chips this many seconds before and after the event
-- exists: event_id in events.event_id
-- example: iu-tracks query STORE event_chips --param event_id=3f2a... --param per_track=3 --format json -o chips.json
-- columns: event_id, ord, track_id, role, t, format, width_px, height_px, n_bytes, image
WITH ev AS (
    SELECT event_id, t_start, t_end, track_a, track_b,
           coalesce(members, list_filter([track_a, track_b], x -> x IS NOT NULL)) AS actors
    FROM events
    WHERE event_id = $event_id
),
actor AS (
    SELECT event_id, t_start, t_end, track_a, track_b,
           unnest(actors) AS track_id, unnest(range(1, len(actors) + 1)) AS ord
    FROM ev
),
near AS (
    SELECT a.event_id, a.ord, a.track_id,
           CASE WHEN a.track_id = a.track_a THEN 'a' WHEN a.track_id = a.track_b THEN 'b' ELSE 'member' END AS role,
           ch.t, ch.format, ch.width_px, ch.height_px, octet_length(ch.image) AS n_bytes, ch.image,
           abs(epoch_us(ch.t) - (epoch_us(a.t_start) + epoch_us(a.t_end)) // 2) AS off_us
    FROM actor a
    JOIN chips ch
      ON ch.track_id = a.track_id
     AND ch.t >= a.t_start - to_microseconds(CAST(round($margin_s * 1e6) AS BIGINT))
     AND ch.t <= a.t_end + to_microseconds(CAST(round($margin_s * 1e6) AS BIGINT))
)
SELECT event_id, ord, track_id, role, t, format, width_px, height_px, n_bytes, image
FROM near
QUALIFY row_number() OVER (PARTITION BY track_id ORDER BY off_us, t) <= $per_track
ORDER BY ord, t
