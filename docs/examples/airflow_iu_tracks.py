"""An Airflow DAG: ingest the tracker files that arrived, then extract events, every 10 minutes.

Each task is one iu-tracks command; a failed command changed nothing, so Airflow's retries are
safe, and max_active_runs=1 keeps runs of the DAG from overlapping (the store's writer lock
would refuse an overlapping writer anyway).
"""

from datetime import datetime, timedelta

from airflow import DAG
from airflow.operators.bash import BashOperator

STORE = "/data/site1"
IU = "/opt/iu-tracks/.venv/bin/iu-tracks"

with DAG(
    dag_id="iu_tracks_site1",
    start_date=datetime(2026, 6, 1),
    schedule=timedelta(minutes=10),
    catchup=False,
    max_active_runs=1,
    default_args={"retries": 3, "retry_delay": timedelta(minutes=2)},
) as dag:
    # files land in incoming/<sensor>/*.txt; re-ingesting a file adds nothing, so no bookkeeping here
    ingest = BashOperator(
        task_id="ingest",
        bash_command=(
            f"for d in /data/incoming/*/; do s=$(basename $d); "
            f"for f in $d*.txt; do [ -e \"$f\" ] || continue; "
            f"{IU} ingest {STORE} \"$f\" --sensor $s --format mot --fps 10 "
            f"--start $(head -c 20 \"$f.start\") --quiet; rc=$?; [ $rc -eq 0 ] || [ $rc -eq 3 ] || exit $rc; "
            f"done; done"
        ),
    )
    extract = BashOperator(task_id="extract", bash_command=f"{IU} extract {STORE} --quiet")
    ingest >> extract
