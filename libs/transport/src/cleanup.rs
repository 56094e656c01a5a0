//! Removal of dead processes' iceoryx2 resources, and the check that none are left.

use std::path::{Path, PathBuf};

use iceoryx2::node::{Node, NodeState, NodeView};
use iceoryx2::prelude::CallbackProgression;

use crate::config::PipelineSection;
use crate::{IoxService, TransportError};

/// Directories where iceoryx2 keeps its state on Linux.
pub const IOX_STATE_DIRS: [&str; 2] = ["/dev/shm", "/tmp/iceoryx2"];

/// Removes the stale iceoryx2 resources (ports, node entries, orphaned services) of every
/// dead node of the pipeline; returns how many dead nodes were cleaned.
///
/// A node is dead when its process is gone without closing it (SIGKILL, crash). The ports of
/// living processes are not touched: their connections to the dead ports are dropped and
/// they keep working.
pub fn remove_dead_nodes(pipeline: &PipelineSection) -> Result<usize, TransportError> {
    let cfg = crate::iox_config(pipeline)?;
    let mut cleaned = 0;
    let mut failures = Vec::new();
    Node::<IoxService>::list(&cfg, |state| {
        if let NodeState::Dead(view) = state {
            let name = format!("{:?}", view.id());
            match view.try_remove_stale_resources() {
                Ok(()) => cleaned += 1,
                Err(e) => failures.push(format!("{name}: {e:?}")),
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::Node {
        message: format!("cannot list nodes: {e:?}"),
    })?;
    if !failures.is_empty() {
        tracing::warn!(?failures, "some dead nodes could not be cleaned yet");
    }
    Ok(cleaned)
}

/// Files of the pipeline (those whose name starts with its `iox_prefix`) left in the
/// iceoryx2 state directories.
pub fn residue(pipeline: &PipelineSection) -> Vec<PathBuf> {
    let mut found = Vec::new();
    for dir in IOX_STATE_DIRS {
        collect(Path::new(dir), &pipeline.iox_prefix, &mut found, 0);
    }
    found
}

fn collect(dir: &Path, prefix: &str, found: &mut Vec<PathBuf>, depth: usize) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name();
        if name.to_string_lossy().starts_with(prefix) {
            found.push(path.clone());
        }
        if depth < 4 && entry.file_type().map(|t| t.is_dir()).unwrap_or(false) {
            collect(&path, prefix, found, depth + 1);
        }
    }
}

/// Removes the pipeline's iceoryx2 domain segment (a small persistent node counter that
/// iceoryx2 itself never deletes), after cleaning dead nodes.
///
/// Refuses (returns `Ok(false)`) while any node of the pipeline is still alive, so it cannot
/// pull the segment from under a running process. The supervisor calls it after its last
/// child has exited; tests call it after dropping their runtimes.
pub fn remove_domain_if_unused(pipeline: &PipelineSection) -> Result<bool, TransportError> {
    remove_dead_nodes(pipeline)?;
    let cfg = crate::iox_config(pipeline)?;
    let mut in_use = false;
    Node::<IoxService>::list(&cfg, |state| {
        if !matches!(state, NodeState::Dead(_)) {
            in_use = true;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::Node {
        message: format!("cannot list nodes: {e:?}"),
    })?;
    if in_use {
        return Ok(false);
    }
    // SAFETY: no node of this pipeline's domain (its own iceoryx2 file prefix) is alive, so
    // no process uses the segment; a node created later recreates it.
    unsafe { iceoryx2::testing::remove_global_mgmt_segment::<IoxService>(&cfg) }.map_err(|e| {
        TransportError::Node {
            message: format!("cannot remove the domain segment: {e:?}"),
        }
    })
}
