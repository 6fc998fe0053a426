-- Sharded Monte Carlo: a training's runs split into fixed run ranges (per set and scenario).
-- Every replica's workers claim pending shards under leases (FOR UPDATE SKIP LOCKED) and store
-- their features (little-endian f64 bits); the job's owner assembles them. A shard's row stays
-- (features dropped) once its job has its classifier, saying who computed it, and goes with
-- its job's record.
CREATE TABLE shards (
    job text NOT NULL REFERENCES jobs (name) ON DELETE CASCADE,
    set_index smallint NOT NULL CHECK (set_index BETWEEN 0 AND 2),
    scenario integer NOT NULL CHECK (scenario >= 0),
    run_start integer NOT NULL CHECK (run_start >= 0),
    run_end integer NOT NULL CHECK (run_end > run_start),
    owner text,
    lease_until timestamptz,
    claims integer NOT NULL DEFAULT 0,
    done boolean NOT NULL DEFAULT false,
    computed_by text,
    features bytea,
    created_at timestamptz NOT NULL DEFAULT now(),
    PRIMARY KEY (job, set_index, scenario, run_start)
);
CREATE INDEX shards_pending ON shards (created_at) WHERE NOT done;
-- Cancellation from any replica: a flag the job's owner sees when it renews its lease.
ALTER TABLE jobs ADD COLUMN cancel_requested boolean NOT NULL DEFAULT false;
