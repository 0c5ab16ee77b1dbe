//! The writer's state as the operator sees it (in `/metrics`, `/status` and the `database`
//! alarm).

use std::collections::BTreeMap;

/// The writer's state as the operator sees it.
/// (Served as [`crate::views::StoreHealthJson`].)
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StoreHealth {
    /// Why the last write failed, while writes fail (`null` once a batch commits again).
    pub error: Option<String>,
    /// Records waiting to be written, by table.
    pub waiting: BTreeMap<String, u64>,
    /// Records that could not be written and were dropped, by table, since the start.
    pub lost: BTreeMap<String, u64>,
    /// Failed write attempts since the start.
    pub write_failures: u64,
    /// Records waiting in the spool file for the database (a shared database only).
    pub spooled: u64,
    /// Why writes to the shared database are held (another live station took this station's
    /// id): what would be written waits in the spool.
    pub held: Option<String>,
}

impl StoreHealth {
    /// Records waiting, all tables.
    pub fn waiting_total(&self) -> u64 {
        self.waiting.values().sum()
    }

    /// Records lost, all tables.
    pub fn lost_total(&self) -> u64 {
        self.lost.values().sum()
    }

    /// "3 audit, 12 events" (or "none").
    pub fn describe(counts: &BTreeMap<String, u64>) -> String {
        let parts: Vec<String> =
            counts.iter().filter(|(_, n)| **n > 0).map(|(t, n)| format!("{n} {t}")).collect();
        if parts.is_empty() { "none".into() } else { parts.join(", ") }
    }
}

impl From<StoreHealth> for crate::views::StoreHealthJson {
    fn from(h: StoreHealth) -> Self {
        crate::views::StoreHealthJson {
            error: h.error,
            waiting: h.waiting,
            lost: h.lost,
            write_failures: h.write_failures,
            spooled: h.spooled,
            held: h.held,
        }
    }
}
