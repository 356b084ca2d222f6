//! The SQLite store: one file `myomesh.sqlite` in the data dir, WAL journal with
//! `synchronous = FULL` (a commit is on disk before the request that made it is answered),
//! versioned migrations ([`schema`]), typed queries ([`queries`]).
//!
//! There is one connection behind a mutex and it is only ever used on blocking threads
//! ([`Store::call`] runs a closure under `spawn_blocking`): SQLite sees one writer and the
//! async threads never wait on disk.

pub mod schema;
pub mod queries;

use std::path::Path;
use std::sync::{Arc, Mutex, MutexGuard};

use rusqlite::Connection;

use crate::error::ApiError;

/// The database of a data dir.
#[derive(Debug, Clone)]
pub struct Store {
    conn: Arc<Mutex<Connection>>,
}

impl Store {
    /// Opens (creating and migrating) `DIR/myomesh.sqlite`.
    pub fn open(dir: &Path) -> rusqlite::Result<Store> {
        let mut conn = Connection::open(dir.join("myomesh.sqlite"))?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "FULL")?;
        conn.pragma_update(None, "foreign_keys", "ON")?;
        conn.busy_timeout(std::time::Duration::from_secs(10))?;
        schema::migrate(&mut conn)?;
        Ok(Store { conn: Arc::new(Mutex::new(conn)) })
    }

    /// Runs `f` with the connection on a blocking thread.
    pub async fn call<T, F>(&self, f: F) -> Result<T, ApiError>
    where
        T: Send + 'static,
        F: FnOnce(&mut Connection) -> Result<T, ApiError> + Send + 'static,
    {
        let store = self.clone();
        tokio::task::spawn_blocking(move || f(&mut store.lock())).await?
    }

    /// The connection, for code already on a blocking thread.
    pub fn lock(&self) -> MutexGuard<'_, Connection> {
        // A panic while holding the lock leaves no half-done transaction (it rolls back on
        // drop), so the connection is still usable.
        self.conn.lock().unwrap_or_else(|e| e.into_inner())
    }
}
