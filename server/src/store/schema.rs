//! Versioned migrations. `PRAGMA user_version` holds the number of migrations applied; each
//! migration runs in its own transaction. Append new migrations, never edit old ones.

use rusqlite::Connection;

/// The migrations, in order.
const MIGRATIONS: &[&str] = &[
    // 1: surfaces, jobs, events, artifacts, idempotency keys, pools.
    "CREATE TABLE surfaces (
        id TEXT PRIMARY KEY,
        owner TEXT NOT NULL,
        sha256 TEXT NOT NULL,
        bytes INTEGER NOT NULL,
        triangles INTEGER NOT NULL,
        bbox TEXT NOT NULL,
        closed INTEGER NOT NULL,
        single_loop_z TEXT,
        created_at REAL NOT NULL,
        UNIQUE (owner, sha256)
    );
    CREATE TABLE jobs (
        seq INTEGER PRIMARY KEY AUTOINCREMENT,
        id TEXT NOT NULL UNIQUE,
        owner TEXT NOT NULL,
        state TEXT NOT NULL,
        spec TEXT NOT NULL,
        surface TEXT NOT NULL REFERENCES surfaces (id),
        ranks INTEGER NOT NULL,
        stage TEXT,
        level INTEGER,
        progress REAL NOT NULL DEFAULT 0,
        created_at REAL NOT NULL,
        started_at REAL,
        finished_at REAL,
        attempts INTEGER NOT NULL DEFAULT 0,
        max_attempts INTEGER NOT NULL,
        error TEXT,
        artifacts_expired INTEGER NOT NULL DEFAULT 0,
        pool TEXT,
        lease_id TEXT UNIQUE,
        lease_expires REAL,
        cancel_pending INTEGER NOT NULL DEFAULT 0,
        last_event INTEGER NOT NULL DEFAULT 0
    );
    CREATE INDEX jobs_owner ON jobs (owner, seq);
    CREATE INDEX jobs_state ON jobs (state, seq);
    CREATE TABLE events (
        job_id TEXT NOT NULL,
        id INTEGER NOT NULL,
        at REAL NOT NULL,
        kind TEXT NOT NULL,
        PRIMARY KEY (job_id, id)
    ) WITHOUT ROWID;
    CREATE TABLE artifacts (
        job_id TEXT NOT NULL,
        name TEXT NOT NULL,
        bytes INTEGER NOT NULL,
        sha256 TEXT NOT NULL,
        PRIMARY KEY (job_id, name)
    ) WITHOUT ROWID;
    CREATE TABLE idempotency (
        owner TEXT NOT NULL,
        key TEXT NOT NULL,
        body_sha256 TEXT NOT NULL,
        job_id TEXT NOT NULL,
        created_at REAL NOT NULL,
        PRIMARY KEY (owner, key)
    ) WITHOUT ROWID;
    CREATE TABLE pools (
        id TEXT PRIMARY KEY,
        name TEXT NOT NULL,
        ranks INTEGER NOT NULL,
        registered_at REAL NOT NULL,
        last_seen REAL NOT NULL
    );",
];

/// The schema version this build writes.
pub const VERSION: usize = MIGRATIONS.len();

/// Applies the migrations the database has not seen. A database newer than this build is
/// refused rather than misread.
pub fn migrate(conn: &mut Connection) -> rusqlite::Result<()> {
    let current: usize = conn.pragma_query_value(None, "user_version", |r| r.get(0))?;
    if current > VERSION {
        return Err(rusqlite::Error::InvalidParameterName(format!(
            "the database has schema version {current}, this server knows only {VERSION}; use a newer server"
        )));
    }
    for (i, sql) in MIGRATIONS.iter().enumerate().skip(current) {
        let tx = conn.transaction()?;
        tx.execute_batch(sql)?;
        tx.pragma_update(None, "user_version", i + 1)?;
        tx.commit()?;
        tracing::info!(version = i + 1, "applied migration");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn migrations_apply_once() {
        let mut c = Connection::open_in_memory().unwrap();
        migrate(&mut c).unwrap();
        migrate(&mut c).unwrap();
        let v: usize = c.pragma_query_value(None, "user_version", |r| r.get(0)).unwrap();
        assert_eq!(v, VERSION);
    }
}
