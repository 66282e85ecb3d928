-- answers: How fast do movers of each class go: the distribution of observed speeds per class?
--   Percentiles are of speeds rounded to bin_mps: the p-th is the smallest rounded speed with at
--   least p % of the samples at or below it. Mean and max are of the unrounded speeds.
-- param: start timestamp default=null  only samples at or after this time
-- param: end timestamp default=null  only samples before this time
-- param: class str default=null  only this class
-- param: min_speed_mps float default=0  ignore samples slower than this (e.g. 0.3 to leave out standing)
-- param: bin_mps float default=0.01  resolution of the percentiles, m/s
-- example: iu-tracks query STORE speed_distribution
-- example: iu-tracks query STORE speed_distribution --param min_speed_mps=0.3 --param class=vehicle
-- columns: class, n_obs, mean_mps, p10_mps, p50_mps, p90_mps, max_mps
WITH cls AS (  -- each class a small integer (0 = 'unknown'), so the histogram groups by two integers
    SELECT class, CASE WHEN class = 'unknown' THEN 0 ELSE CAST(row_number() OVER (ORDER BY class) AS INTEGER) END AS code
    FROM (SELECT DISTINCT coalesce(class, 'unknown') AS class FROM tracks UNION SELECT 'unknown')
),
tc AS (
    SELECT tr.track_id, cls.class, cls.code
    FROM tracks tr JOIN cls ON cls.class = coalesce(tr.class, 'unknown')
),
hc AS (  -- a histogram: one pass, no sort of the samples; a sample of a track not in tracks is 'unknown'
    SELECT coalesce(tc.code, 0) AS code,
           round(o.speed_mps / CASE WHEN $bin_mps > 0 THEN $bin_mps ELSE error('--param bin_mps must be > 0') END) AS b,  -- a whole number (DOUBLE: no cast per sample)
           count(*) AS n, sum(o.speed_mps) AS sum_v, max(o.speed_mps) AS max_v
    FROM observations o
    LEFT JOIN tc ON tc.track_id = o.track_id
    WHERE o.speed_mps IS NOT NULL AND o.speed_mps >= $min_speed_mps
      AND ($start IS NULL OR o.t >= $start)
      AND ($end IS NULL OR o.t < $end)
      AND ($class IS NULL OR coalesce(tc.class, 'unknown') = $class)
    GROUP BY ALL
),
h AS (
    SELECT cls.class, hc.b, hc.n, hc.sum_v, hc.max_v FROM hc JOIN cls ON cls.code = hc.code
),
c AS (
    SELECT *,
           sum(n) OVER (PARTITION BY class ORDER BY b ROWS UNBOUNDED PRECEDING) AS at_or_below,
           sum(n) OVER (PARTITION BY class) AS total
    FROM h
)
SELECT
    class,
    any_value(total) AS n_obs,
    sum(sum_v) / any_value(total) AS mean_mps,
    round(min(b) FILTER (WHERE at_or_below * 100 >= total * 10) * $bin_mps, 9) AS p10_mps,
    round(min(b) FILTER (WHERE at_or_below * 100 >= total * 50) * $bin_mps, 9) AS p50_mps,
    round(min(b) FILTER (WHERE at_or_below * 100 >= total * 90) * $bin_mps, 9) AS p90_mps,
    max(max_v) AS max_mps
FROM c
GROUP BY class
ORDER BY class
