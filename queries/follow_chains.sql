-- answers: Which FOLLOW chains were there (C follows B follows A ...), with their members in
--   column order from the leader back, and over which common interval?
-- param: start timestamp default=null  only FOLLOW events ending at or after this time
-- param: end timestamp default=null  only FOLLOW events starting before this time
-- param: min_tracks int default=2  only chains of at least this many tracks (2 = single FOLLOWs too)
-- example: iu-tracks query STORE follow_chains --param min_tracks=3
-- columns: leader, members, n_tracks, t_start, t_end, duration_s
WITH RECURSIVE f AS (
    SELECT track_a AS follower, track_b AS leader, t_start, t_end
    FROM events
    WHERE type = 'FOLLOW' AND track_a IS NOT NULL AND track_b IS NOT NULL
      AND ($start IS NULL OR t_end >= $start)
      AND ($end IS NULL OR t_start < $end)
),
chain(members, tail, t_start, t_end) AS (
    -- a chain starts at a head: a leader that follows nobody while it leads
    SELECT [f.leader, f.follower], f.follower, f.t_start, f.t_end
    FROM f
    WHERE NOT EXISTS (
        SELECT 1 FROM f g
        WHERE g.follower = f.leader AND g.t_start <= f.t_end AND f.t_start <= g.t_end
    )
    UNION ALL
    SELECT list_append(c.members, f.follower), f.follower,
           greatest(c.t_start, f.t_start), least(c.t_end, f.t_end)
    FROM chain c
    JOIN f ON f.leader = c.tail AND f.t_start <= c.t_end AND c.t_start <= f.t_end
    WHERE NOT list_contains(c.members, f.follower)
)
SELECT
    c.members[1] AS leader,
    c.members,
    len(c.members) AS n_tracks,
    c.t_start,
    c.t_end,
    (epoch_us(c.t_end) - epoch_us(c.t_start)) / 1e6 AS duration_s
FROM chain c
WHERE len(c.members) >= $min_tracks
  AND NOT EXISTS (  -- only maximal chains: none that one more follower would extend
      SELECT 1 FROM f
      WHERE f.leader = c.tail AND f.t_start <= c.t_end AND c.t_start <= f.t_end
        AND NOT list_contains(c.members, f.follower)
  )
ORDER BY c.t_start, leader, n_tracks DESC
