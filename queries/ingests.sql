-- answers: What was ingested into the store, newest first: each ingest's id (for `forget --ingest`
--   and `ingest --replace`), sensor, file, format, when, and its rows (read, valid, rejected)?
-- param: sensor str default=null  only this sensor's ingests (default: every sensor)
-- param: since timestamp default=null  only ingests finished at or after this time (ISO 8601 UTC)
-- example: iu-tracks query STORE ingests --param sensor=cam1
-- columns: ingest_id, sensor, file, format, finished, n_rows, n_valid, n_rejected, reject_file
SELECT i.ingest_id, i.sensor, i.file, i.format, r.finished, i.n_rows, i.n_valid, i.n_rejected, i.reject_file
FROM ingests i
LEFT JOIN runs r ON r.run_id = i.ingest_id
WHERE ($sensor IS NULL OR i.sensor = $sensor) AND ($since IS NULL OR r.finished >= $since)
ORDER BY r.finished DESC NULLS LAST, i.ingest_id DESC
