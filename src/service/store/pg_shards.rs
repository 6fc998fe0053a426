//! The shard table of the PostgreSQL store ([`super::shards::ShardBackend`], migration 4):
//! claims with `SELECT … FOR UPDATE SKIP LOCKED` under leases, as the job queue's.

use std::time::Duration;

use afdi_core::diagnosis::shards::ShardKey;

use super::StoreError;
use super::postgres::Postgres;
use super::shards::{Claimed, ShardBackend, ShardCount, ShardRecord, set_of};

fn int(v: usize) -> i32 {
    i32::try_from(v).unwrap_or(i32::MAX)
}

fn key_of(set: i16, scenario: i32, start: i32, end: i32) -> Option<ShardKey> {
    Some(ShardKey {
        set: set_of(set)?,
        scenario: usize::try_from(scenario).ok()?,
        runs: usize::try_from(start).ok()?..usize::try_from(end).ok()?,
    })
}

/// The columns of a shard's primary key, as parameters.
fn pk(shard: &Claimed) -> (String, i16, i32, i32) {
    (
        shard.job.clone(),
        shard.key.set as i16,
        int(shard.key.scenario),
        int(shard.key.runs.start),
    )
}

impl ShardBackend for Postgres {
    fn plan_shards(&self, job: &str, keys: &[ShardKey]) -> Result<usize, StoreError> {
        let rows: Vec<(i16, i32, i32, i32)> = keys
            .iter()
            .map(|k| {
                (
                    k.set as i16,
                    int(k.scenario),
                    int(k.runs.start),
                    int(k.runs.end),
                )
            })
            .collect();
        self.call(|client| {
            let mut tx = client.transaction()?;
            // one planner at a time per job (its owner; a taker-over after it)
            tx.execute("SELECT 1 FROM jobs WHERE name = $1 FOR UPDATE", &[&job])?;
            let existing: i64 = tx
                .query_one("SELECT count(*) FROM shards WHERE job = $1", &[&job])?
                .get(0);
            if existing > 0 {
                tx.commit()?;
                return Ok(usize::try_from(existing).unwrap_or(0));
            }
            let statement = tx.prepare(
                "INSERT INTO shards (job, set_index, scenario, run_start, run_end) \
                 VALUES ($1, $2, $3, $4, $5)",
            )?;
            for (set, scenario, start, end) in &rows {
                tx.execute(&statement, &[&job, set, scenario, start, end])?;
            }
            tx.commit()?;
            Ok(rows.len())
        })
    }

    fn claim_shard(&self, owner: &str, lease: Duration) -> Result<Option<Claimed>, StoreError> {
        let seconds = lease.as_secs_f64();
        let row = self.call(|client| {
            Ok(client.query_opt(
                "WITH candidate AS ( \
                     SELECT job, set_index, scenario, run_start FROM shards \
                     WHERE NOT done AND (owner IS NULL OR lease_until < now()) \
                     ORDER BY created_at, job, set_index, scenario, run_start \
                     LIMIT 1 FOR UPDATE SKIP LOCKED) \
                 UPDATE shards s SET owner = $1, lease_until = now() + make_interval(secs => $2), \
                     claims = s.claims + 1 \
                 FROM candidate c WHERE s.job = c.job AND s.set_index = c.set_index \
                     AND s.scenario = c.scenario AND s.run_start = c.run_start \
                 RETURNING s.job, s.set_index, s.scenario, s.run_start, s.run_end",
                &[&owner, &seconds],
            )?)
        })?;
        Ok(row.and_then(|r| {
            Some(Claimed {
                job: r.get(0),
                key: key_of(r.get(1), r.get(2), r.get(3), r.get(4))?,
            })
        }))
    }

    fn renew_shard(
        &self,
        owner: &str,
        shard: &Claimed,
        lease: Duration,
    ) -> Result<bool, StoreError> {
        let seconds = lease.as_secs_f64();
        let (job, set, scenario, start) = pk(shard);
        self.call(|client| {
            let n = client.execute(
                "UPDATE shards SET lease_until = now() + make_interval(secs => $6) \
                 WHERE job = $1 AND set_index = $2 AND scenario = $3 AND run_start = $4 \
                 AND owner = $5 AND NOT done",
                &[&job, &set, &scenario, &start, &owner, &seconds],
            )?;
            Ok(n == 1)
        })
    }

    fn complete_shard(
        &self,
        owner: &str,
        shard: &Claimed,
        features: &[u8],
    ) -> Result<bool, StoreError> {
        let (job, set, scenario, start) = pk(shard);
        self.call(|client| {
            let n = client.execute(
                "UPDATE shards SET done = true, features = $6, computed_by = $5, owner = NULL, \
                     lease_until = NULL \
                 WHERE job = $1 AND set_index = $2 AND scenario = $3 AND run_start = $4 AND NOT done",
                &[&job, &set, &scenario, &start, &owner, &features],
            )?;
            Ok(n == 1)
        })
    }

    fn count_shards(&self, job: &str) -> Result<ShardCount, StoreError> {
        let row = self.call(|client| {
            Ok(client.query_one(
                "SELECT count(*) FILTER (WHERE done), count(*) FROM shards WHERE job = $1",
                &[&job],
            )?)
        })?;
        let (done, total): (i64, i64) = (row.get(0), row.get(1));
        Ok(ShardCount {
            done: usize::try_from(done).unwrap_or(0),
            total: usize::try_from(total).unwrap_or(0),
        })
    }

    fn shard_features(&self, job: &str) -> Result<Vec<(ShardKey, Vec<u8>)>, StoreError> {
        let rows = self.call(|client| {
            Ok(client.query(
                "SELECT set_index, scenario, run_start, run_end, features FROM shards \
                 WHERE job = $1 AND done AND features IS NOT NULL \
                 ORDER BY set_index, scenario, run_start",
                &[&job],
            )?)
        })?;
        Ok(rows
            .iter()
            .filter_map(|r| Some((key_of(r.get(0), r.get(1), r.get(2), r.get(3))?, r.get(4))))
            .collect())
    }

    fn shard_records(&self, job: &str) -> Result<Vec<ShardRecord>, StoreError> {
        let rows = self.call(|client| {
            Ok(client.query(
                "SELECT set_index, scenario, run_start, run_end, computed_by, claims FROM shards \
                 WHERE job = $1 ORDER BY set_index, scenario, run_start",
                &[&job],
            )?)
        })?;
        Ok(rows
            .iter()
            .filter_map(|r| {
                Some(ShardRecord {
                    key: key_of(r.get(0), r.get(1), r.get(2), r.get(3))?,
                    computed_by: r.get(4),
                    claims: u32::try_from(r.get::<_, i32>(5)).unwrap_or(0),
                })
            })
            .collect())
    }

    fn drop_features(&self, job: &str) -> Result<(), StoreError> {
        self.call(|client| {
            client.execute("UPDATE shards SET features = NULL WHERE job = $1", &[&job])?;
            Ok(())
        })
    }

    fn remove_shards(&self, job: &str) -> Result<(), StoreError> {
        self.call(|client| {
            client.execute("DELETE FROM shards WHERE job = $1", &[&job])?;
            Ok(())
        })
    }
}
