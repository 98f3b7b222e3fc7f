//! Patch lifecycle states and the events of the manager (one line of `events.jsonl` each).

use serde::Serialize;

use crate::metrics::Event;

/// Identifier of a leased patch, unique over a manager's life (never reused).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(transparent)]
pub struct PatchId(pub u64);

impl std::fmt::Display for PatchId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "patch {}", self.0)
    }
}

/// Where a patch is in its life.
///
/// `Free -> Staging -> Settling -> FadingIn -> Active <-> AtRest -> Reverting -> Free`; a
/// contact wakes `AtRest` (and cancels `Reverting`) back to `Active`; a fault in any state
/// restores the leased region and returns the patch to `Free`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PatchState {
    /// In the pool, not leased (the state a patch leaves at its lease and returns to).
    Free,
    /// Converted to granules; its chunks are uploaded within the byte budget per frame.
    Staging,
    /// Uploaded; stepped hidden until it settles (`settle_frames` or at rest).
    Settling,
    /// Settled; stepped and drawn with an alpha rising from 0 to 1 over `fade_in_s`.
    FadingIn,
    /// Stepped every frame, drawn.
    Active,
    /// Not stepped (the backend reports rest), still drawn.
    AtRest,
    /// Idle for `revert_after_s`: its particles are converted back into the heightfield from
    /// the next update on, in slices within the conversion budget, still drawn until the
    /// splice (a contact before then cancels it).
    Reverting,
}

/// Why something happened.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Reason {
    /// A patch was asked for.
    Requested,
    /// All chunks of the patch are uploaded.
    Uploaded,
    /// The hidden settle ran its frames or came to rest.
    Settled,
    /// The fade-in finished.
    FadedIn,
    /// The backend reported the patch at rest.
    CameToRest,
    /// A contact (an object touching the patch).
    Contact,
    /// No contact for `revert_after_s`.
    Idle,
    /// The particles were written back into the heightfield.
    Reverted,
    /// The backend failed, produced non-finite or runaway values, or a conversion failed;
    /// the leased region was restored from its snapshot.
    Fault,
    /// The request overlaps a live patch.
    Overlap,
    /// Every pooled simulation is leased.
    PoolExhausted,
    /// The request's centre lies inside a live patch, which serves it.
    Merged,
    /// The request's particle scale is finer than the pool's capacity was sized for (more
    /// particles than a pooled simulation holds).
    Capacity,
    /// A live patch whose idle time is up is still moving: its revert waits for rest (sand
    /// reverted before it settles stands higher each cycle).
    AwaitingRest,
    /// A patch reverted though it never came to rest within `revert_rest_wait_s`.
    RestTimeout,
}

/// What kind of event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// A patch changed state (`from` and `to` set).
    Transition,
    /// A contact woke the backend of a patch without changing its state (e.g. while fading
    /// in).
    Woke,
    /// A request was refused (`reason`: `overlap` or `pool_exhausted`).
    Refused,
    /// A request was served by an existing patch (`reason`: `merged`).
    Merged,
    /// A patch's revert is held back (`reason`: `awaiting_rest`).
    RevertHeld,
}

/// One event of the manager.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ManagerEvent {
    /// World time, seconds (the `now` of the call that caused it).
    pub time_s: f64,
    /// The patch (none for a refused request that named none).
    pub patch: Option<PatchId>,
    /// What kind of event.
    pub kind: EventKind,
    /// State before a transition.
    pub from: Option<PatchState>,
    /// State after a transition.
    pub to: Option<PatchState>,
    /// Why.
    pub reason: Reason,
    /// Further detail: the error of a fault, the centre of a refused request.
    pub detail: Option<String>,
}

impl ManagerEvent {
    /// This event as a line of `events.jsonl` ([`crate::metrics::Event`], kind `patch_<kind>`).
    pub fn to_metrics_event(&self) -> Event {
        let kind = match self.kind {
            EventKind::Transition => "patch_transition",
            EventKind::Woke => "patch_woke",
            EventKind::Refused => "patch_refused",
            EventKind::Merged => "patch_merged",
            EventKind::RevertHeld => "patch_revert_held",
        };
        let mut e =
            Event::new(self.time_s, self.patch.map(|p| p.0), kind).with("reason", self.reason);
        if let Some(f) = self.from {
            e = e.with("from", f);
        }
        if let Some(t) = self.to {
            e = e.with("to", t);
        }
        if let Some(d) = &self.detail {
            e = e.with("detail", d);
        }
        e
    }
}
