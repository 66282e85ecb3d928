-- answers: Which sensor tracks make up each site track (one mover across the site's sensors), and when
--   did each member see it? One row per member, in order of first appearance.
-- param: site_track str default=null  only this site track (its id, e.g. cam1:12|cam2:40)
-- param: track str default=null  only the site track holding this sensor track (SENSOR:ID or a linked id)
-- param: min_members int default=1  only site tracks with at least this many members
-- example: iu-tracks query STORE site_track_members --param min_members=2 -o members.csv
-- columns: site_track_id, class, ord, member, sensor, member_t_start, member_t_end, n_members, score
WITH st AS (
    SELECT * FROM site_tracks
    WHERE n_members >= $min_members
      AND ($site_track IS NULL OR site_track_id = $site_track)
      AND ($track IS NULL OR list_contains([m.track_id FOR m IN members], $track)
           OR site_track_id IN (SELECT s.site_track_id FROM site_tracks s, tracks t
                                WHERE t.track_id = $track
                                  AND list_contains([m.track_id FOR m IN s.members], COALESCE(t.linked_id, t.track_id))))
),
m AS (
    SELECT site_track_id, class, n_members, score, t_start,
           unnest(members) AS mem, unnest(range(1, len(members) + 1)) AS ord
    FROM st
)
SELECT site_track_id, class, ord, mem.track_id AS member, mem.sensor AS sensor,
       mem.t_start AS member_t_start, mem.t_end AS member_t_end, n_members, score
FROM m
ORDER BY t_start, site_track_id, ord
