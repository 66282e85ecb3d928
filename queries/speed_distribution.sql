-- answers: How fast do movers of each class go: the distribution of observed speeds per class?
-- param: start timestamp default=null  only samples at or after this time
-- param: end timestamp default=null  only samples before this time
-- param: class str default=null  only this class
-- param: min_speed_mps float default=0  ignore samples slower than this (e.g. 0.3 to leave out standing)
-- example: iu-tracks query STORE speed_distribution
-- example: iu-tracks query STORE speed_distribution --param min_speed_mps=0.3 --param class=vehicle
-- columns: class, n_obs, n_tracks, mean_mps, p10_mps, p50_mps, p90_mps, max_mps
WITH s AS (
    SELECT coalesce(tr.class, 'unknown') AS class, o.track_id, o.speed_mps
    FROM observations o
    LEFT JOIN tracks tr ON tr.track_id = o.track_id
    WHERE o.speed_mps IS NOT NULL AND o.speed_mps >= $min_speed_mps
      AND ($start IS NULL OR o.t >= $start)
      AND ($end IS NULL OR o.t < $end)
),
q AS (
    SELECT class, count(*) AS n_obs, count(DISTINCT track_id) AS n_tracks, avg(speed_mps) AS mean_mps,
           quantile_cont(speed_mps, [0.1, 0.5, 0.9]) AS p, max(speed_mps) AS max_mps
    FROM s
    WHERE $class IS NULL OR class = $class
    GROUP BY class
)
SELECT class, n_obs, n_tracks, mean_mps, p[1] AS p10_mps, p[2] AS p50_mps, p[3] AS p90_mps, max_mps
FROM q
ORDER BY class
