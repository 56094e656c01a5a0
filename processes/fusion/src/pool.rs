//! The block pool: every voxel block of the map in one memory mapping, with a per-transaction
//! undo journal, so that a map in a file under `/dev/shm` survives a crash of the process.
//!
//! # Layout
//!
//! | offset | size | content |
//! | --- | --- | --- |
//! | 0 | 4096 | [`PoolHeader`]: magic, geometry, `committed_generation`, `undo_generation`, `undo_count`, two [`CommitRecord`]s |
//! | `blocks_offset` | `capacity × 8208` | `shared_types::VoxelBlock` per slot (block index + 512 voxels) |
//! | `undo_offset` | `capacity × 8224` | [`UndoEntry`]: pre-image of a slot changed by the open transaction |
//!
//! The file is sparse: pages cost memory only once written, so the capacity can be generous.
//! An anonymous mapping with the same layout (and the journal switched off) serves the offline
//! tools and benchmarks, so that there is one code path.
//!
//! # Transactions (one per integrated frame, label update, merge or reset)
//!
//! 1. [`Pool::preserve`]: before a slot that belongs to the committed map (`slot <
//!    slot_count`) is written, its 8 KiB pre-image is appended to the undo area; then
//!    `undo_count` and `undo_generation = committed_generation + 1` are stored (release
//!    order). Slots at or above the committed `slot_count` are new in this transaction and
//!    need no pre-image.
//! 2. The blocks are changed in place.
//! 3. [`Pool::commit`]: the map's small state (slot count, label counter, frame counter, area
//!    of interest, merges) is written to `records[(g + 1) % 2]`, then
//!    `committed_generation = g + 1` is stored (release order). That single aligned 8-byte
//!    store is the commit point.
//!
//! # Recovery ([`Pool::open_file`] of an existing file)
//!
//! With `g = committed_generation`: if `undo_generation == g + 1`, a transaction was in flight
//! and its pre-images are copied back (newest entry first, so a slot saved twice gets its
//! oldest image), then `undo_generation = g` is stored. Restoring is idempotent, so a crash
//! during recovery is recovered by the next start. The state is `records[g % 2]`; slots at or
//! above its `slot_count` are garbage and are zeroed when they are allocated again.
//!
//! Invariant: after any crash, the blocks `0..slot_count` hold exactly the map of the last
//! committed transaction. This relies on the page cache (tmpfs) keeping every store the
//! process made before it died, which holds for a process crash or SIGKILL, not for a power
//! loss or a reboot (the pool is in RAM).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};

use memmap2::MmapMut;
use shared_types::{VOXELS_PER_BLOCK, Voxel, VoxelBlock};

/// File magic (and layout version in its last two characters).
pub const MAGIC: [u8; 8] = *b"RGFUSE01";
/// Layout version of the pool file.
pub const POOL_VERSION: u32 = 1;
/// Bytes reserved for the header.
pub const HEADER_BYTES: usize = 4096;
/// Merges one commit record can carry (more are committed in further transactions).
pub const MAX_MERGES_PER_COMMIT: usize = 32;

/// The map's small state, written with every commit.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct CommitRecord {
    /// Generation of this record (the commit counter).
    pub generation: u64,
    /// Depth frames integrated into the map since it was created or reset.
    pub frames_integrated: u64,
    /// Label frames applied (with their depth frame or later).
    pub label_frames: u64,
    /// `header.sequence` of the last integrated depth frame.
    pub last_depth_sequence: u64,
    /// `header.stamp_ns` of the last integrated depth frame.
    pub last_depth_stamp_ns: u64,
    /// Slots in use: `0..slot_count`.
    pub slot_count: u32,
    /// The next map label to hand out (labels are never reused).
    pub next_label: u32,
    /// 1 when an area of interest is set.
    pub aoi_set: u32,
    /// Valid entries of `merges`.
    pub merge_count: u32,
    /// Centre of the area of interest, world frame, metres.
    pub aoi_center_m: [f32; 3],
    /// Radius of the area of interest, metres.
    pub aoi_radius_m: f32,
    /// Label merges of this transaction, `[from, into]`; re-applied on recovery (idempotent).
    pub merges: [[u32; 2]; MAX_MERGES_PER_COMMIT],
}

impl CommitRecord {
    /// The state of an empty map at generation `generation`.
    pub fn empty(generation: u64) -> Self {
        Self {
            generation,
            next_label: 1,
            ..bytemuck::Zeroable::zeroed()
        }
    }
}

/// The pool file header.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PoolHeader {
    /// [`MAGIC`]; written last when a file is created.
    pub magic: [u8; 8],
    /// [`POOL_VERSION`].
    pub version: u32,
    /// [`HEADER_BYTES`].
    pub header_bytes: u32,
    /// Slots of the pool.
    pub capacity: u32,
    /// `size_of::<VoxelBlock>()`.
    pub block_bytes: u32,
    /// Voxel edge, metres.
    pub voxel_size_m: f32,
    /// Truncation distance, metres.
    pub truncation_m: f32,
    /// Offset of slot 0.
    pub blocks_offset: u64,
    /// Offset of the undo area.
    pub undo_offset: u64,
    /// Length of the file.
    pub file_len: u64,
    /// Generation of the last commit (accessed atomically).
    pub committed_generation: u64,
    /// `committed_generation + 1` while the undo area holds the pre-images of an open
    /// transaction (accessed atomically).
    pub undo_generation: u64,
    /// Valid entries of the undo area (accessed atomically).
    pub undo_count: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// `records[g % 2]` is the state of generation `g`.
    pub records: [CommitRecord; 2],
}

/// One pre-image in the undo area.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct UndoEntry {
    /// The slot the image belongs to.
    pub slot: u32,
    /// Reserved, zero.
    pub reserved: [u32; 3],
    /// The slot's content before the transaction.
    pub block: VoxelBlock,
}

impl core::fmt::Debug for UndoEntry {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("UndoEntry")
            .field("slot", &self.slot)
            .finish_non_exhaustive()
    }
}

const BLOCK_BYTES: usize = core::mem::size_of::<VoxelBlock>();
const UNDO_BYTES: usize = core::mem::size_of::<UndoEntry>();
const _: () = assert!(core::mem::size_of::<PoolHeader>() <= HEADER_BYTES);
const _: () = assert!(BLOCK_BYTES == 16 + VOXELS_PER_BLOCK * core::mem::size_of::<Voxel>());

/// A pool that could not be opened or created.
#[derive(Debug, thiserror::Error)]
pub enum PoolError {
    /// The file could not be created, sized, opened or mapped.
    #[error("{}: {what}: {source}", path.display())]
    Io {
        /// The pool file (`<anonymous>` for an anonymous mapping).
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file exists but was made with another layout or map geometry.
    #[error("{}: existing pool is incompatible: {reason}", path.display())]
    Incompatible {
        /// The pool file.
        path: PathBuf,
        /// What differs.
        reason: String,
    },
    /// The capacity is zero or too large for the address space.
    #[error("block capacity {0} is outside 1..=16777216")]
    Capacity(usize),
}

/// What opening an existing pool found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecoveryReport {
    /// Whether an existing pool was recovered (false: a fresh pool was created).
    pub recovered: bool,
    /// Committed generation found.
    pub generation: u64,
    /// Pre-images copied back (the transaction in flight at the crash was undone).
    pub rolled_back_blocks: u32,
    /// Whether a transaction in flight was undone.
    pub rolled_back: bool,
}

/// The block pool (see the module docs).
pub struct Pool {
    map: MmapMut,
    path: Option<PathBuf>,
    capacity: usize,
    journal: bool,
    committed: CommitRecord,
    working: CommitRecord,
    undo_len: usize,
    undo_published: bool,
}

impl core::fmt::Debug for Pool {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Pool")
            .field("path", &self.path)
            .field("capacity", &self.capacity)
            .field("journal", &self.journal)
            .field("committed", &self.committed.generation)
            .finish_non_exhaustive()
    }
}

/// `(blocks_offset, undo_offset, length)`; without a journal there is no undo area.
fn layout(capacity: usize, journal: bool) -> (u64, u64, u64) {
    let blocks_offset = HEADER_BYTES as u64;
    let undo_offset = blocks_offset + (capacity * BLOCK_BYTES) as u64;
    let undo_offset = undo_offset.next_multiple_of(4096);
    let undo_len = if journal { capacity * UNDO_BYTES } else { 0 };
    let file_len = (undo_offset + undo_len as u64).next_multiple_of(4096);
    (blocks_offset, undo_offset, file_len)
}

fn check_capacity(capacity: usize) -> Result<(), PoolError> {
    if capacity == 0 || capacity > 1 << 24 {
        return Err(PoolError::Capacity(capacity));
    }
    Ok(())
}

impl Pool {
    /// An in-memory pool (anonymous mapping, no journal): for offline tools and benchmarks.
    pub fn anonymous(
        capacity: usize,
        voxel_size_m: f32,
        truncation_m: f32,
    ) -> Result<Self, PoolError> {
        check_capacity(capacity)?;
        let (_, _, file_len) = layout(capacity, false);
        let map = MmapMut::map_anon(file_len as usize).map_err(|source| PoolError::Io {
            path: PathBuf::from("<anonymous>"),
            what: "mapping anonymous memory",
            source,
        })?;
        let mut pool = Self::from_map(map, None, capacity, false);
        pool.initialise(voxel_size_m, truncation_m);
        Ok(pool)
    }

    /// Opens the pool file at `path`: with `recover`, an existing compatible file is recovered
    /// (see the module docs); otherwise, or when there is none, a fresh pool is created (an
    /// existing file is replaced).
    ///
    /// An existing file of another layout or geometry is an [`PoolError::Incompatible`] error
    /// when `recover` is set; the caller decides whether to start fresh instead.
    pub fn open_file(
        path: &Path,
        capacity: usize,
        voxel_size_m: f32,
        truncation_m: f32,
        recover: bool,
    ) -> Result<(Self, RecoveryReport), PoolError> {
        check_capacity(capacity)?;
        let io = |what: &'static str| {
            let path = path.to_path_buf();
            move |source| PoolError::Io { path, what, source }
        };
        if recover && path.exists() {
            let file = std::fs::OpenOptions::new()
                .read(true)
                .write(true)
                .open(path)
                .map_err(io("opening the pool file"))?;
            // SAFETY: the file is this process's own pool; no other process maps it while
            // fusion runs (one fusion process per pipeline).
            let map = unsafe { MmapMut::map_mut(&file) }.map_err(io("mapping the pool file"))?;
            let mut pool = Self::from_map(map, Some(path.to_path_buf()), capacity, true);
            let report = pool.recover(voxel_size_m, truncation_m)?;
            return Ok((pool, report));
        }
        if let Some(dir) = path.parent()
            && !dir.as_os_str().is_empty()
        {
            std::fs::create_dir_all(dir).map_err(io("creating the pool folder"))?;
        }
        let _ = std::fs::remove_file(path);
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(io("creating the pool file"))?;
        let (_, _, file_len) = layout(capacity, true);
        file.set_len(file_len).map_err(io("sizing the pool file"))?;
        // SAFETY: as above.
        let map = unsafe { MmapMut::map_mut(&file) }.map_err(io("mapping the pool file"))?;
        let mut pool = Self::from_map(map, Some(path.to_path_buf()), capacity, true);
        pool.initialise(voxel_size_m, truncation_m);
        Ok((pool, RecoveryReport::default()))
    }

    fn from_map(map: MmapMut, path: Option<PathBuf>, capacity: usize, journal: bool) -> Self {
        Self {
            map,
            path,
            capacity,
            journal,
            committed: CommitRecord::empty(0),
            working: CommitRecord::empty(0),
            undo_len: 0,
            undo_published: false,
        }
    }

    fn header(&self) -> &PoolHeader {
        bytemuck::from_bytes(&self.map[..core::mem::size_of::<PoolHeader>()])
    }

    fn header_mut(&mut self) -> &mut PoolHeader {
        bytemuck::from_bytes_mut(&mut self.map[..core::mem::size_of::<PoolHeader>()])
    }

    fn atomic_u64(&self, offset: usize) -> &AtomicU64 {
        let p = self.map[offset..offset + 8].as_ptr();
        debug_assert_eq!(p as usize % 8, 0);
        // SAFETY: the mapping is page-aligned and `offset` is a multiple of 8 inside the
        // header, so the pointer is valid and aligned for the lifetime of `self`; the field is
        // only accessed through atomics while the pool is open.
        unsafe { &*(p as *const AtomicU64) }
    }

    fn atomic_u32(&self, offset: usize) -> &AtomicU32 {
        let p = self.map[offset..offset + 4].as_ptr();
        // SAFETY: as for `atomic_u64`, 4-byte aligned.
        unsafe { &*(p as *const AtomicU32) }
    }

    fn committed_generation(&self) -> &AtomicU64 {
        self.atomic_u64(core::mem::offset_of!(PoolHeader, committed_generation))
    }

    fn undo_generation(&self) -> &AtomicU64 {
        self.atomic_u64(core::mem::offset_of!(PoolHeader, undo_generation))
    }

    fn undo_count(&self) -> &AtomicU32 {
        self.atomic_u32(core::mem::offset_of!(PoolHeader, undo_count))
    }

    fn initialise(&mut self, voxel_size_m: f32, truncation_m: f32) {
        let capacity = self.capacity;
        let (blocks_offset, undo_offset, file_len) = layout(capacity, self.journal);
        let h = self.header_mut();
        *h = bytemuck::Zeroable::zeroed();
        h.version = POOL_VERSION;
        h.header_bytes = HEADER_BYTES as u32;
        h.capacity = capacity as u32;
        h.block_bytes = BLOCK_BYTES as u32;
        h.voxel_size_m = voxel_size_m;
        h.truncation_m = truncation_m;
        h.blocks_offset = blocks_offset;
        h.undo_offset = undo_offset;
        h.file_len = file_len;
        h.records[0] = CommitRecord::empty(0);
        h.records[1] = CommitRecord::empty(0);
        std::sync::atomic::fence(Ordering::Release);
        self.header_mut().magic = MAGIC;
        self.committed = CommitRecord::empty(0);
        self.working = self.committed;
    }

    fn recover(
        &mut self,
        voxel_size_m: f32,
        truncation_m: f32,
    ) -> Result<RecoveryReport, PoolError> {
        let path = self.path.clone().unwrap_or_default();
        let incompatible = |reason: String| PoolError::Incompatible {
            path: path.clone(),
            reason,
        };
        if self.map.len() < HEADER_BYTES {
            return Err(incompatible(format!(
                "file has {} bytes, less than a header",
                self.map.len()
            )));
        }
        let (blocks_offset, undo_offset, file_len) = layout(self.capacity, true);
        let h = *self.header();
        if h.magic != MAGIC || h.version != POOL_VERSION {
            return Err(incompatible(
                "not a pool file of this version (magic/version)".into(),
            ));
        }
        let checks = [
            ("capacity", u64::from(h.capacity), self.capacity as u64),
            ("block size", u64::from(h.block_bytes), BLOCK_BYTES as u64),
            ("blocks offset", h.blocks_offset, blocks_offset),
            ("undo offset", h.undo_offset, undo_offset),
            ("file length", h.file_len, file_len),
            ("mapped length", self.map.len() as u64, file_len),
        ];
        for (what, found, expected) in checks {
            if found != expected {
                return Err(incompatible(format!(
                    "{what} is {found}, expected {expected}"
                )));
            }
        }
        if h.voxel_size_m != voxel_size_m || h.truncation_m != truncation_m {
            return Err(incompatible(format!(
                "voxel {} m / truncation {} m, configured {voxel_size_m} m / {truncation_m} m",
                h.voxel_size_m, h.truncation_m
            )));
        }
        let g = self.committed_generation().load(Ordering::Acquire);
        let record = h.records[(g % 2) as usize];
        if record.generation != g || record.slot_count as usize > self.capacity {
            return Err(incompatible(format!(
                "commit record of generation {g} is inconsistent (holds generation {}, {} slots)",
                record.generation, record.slot_count
            )));
        }
        let mut report = RecoveryReport {
            recovered: true,
            generation: g,
            ..Default::default()
        };
        if self.undo_generation().load(Ordering::Acquire) == g + 1 {
            let n = (self.undo_count().load(Ordering::Acquire) as usize).min(self.capacity);
            for i in (0..n).rev() {
                let entry = *self.undo_entry(i);
                let slot = entry.slot as usize;
                if slot < self.capacity {
                    *self.block_mut(slot) = entry.block;
                }
            }
            std::sync::atomic::fence(Ordering::Release);
            self.undo_generation().store(g, Ordering::Release);
            report.rolled_back = true;
            report.rolled_back_blocks = n as u32;
        }
        self.committed = record;
        self.working = record;
        Ok(report)
    }

    /// The pool file, if the pool is file-backed.
    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }

    /// Slots of the pool.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Whether transactions keep an undo journal (file-backed pools).
    pub fn journaled(&self) -> bool {
        self.journal
    }

    /// The state of the last commit.
    pub fn committed(&self) -> &CommitRecord {
        &self.committed
    }

    /// The state being built by the open transaction (equal to [`Pool::committed`] right
    /// after a commit).
    pub fn state(&self) -> &CommitRecord {
        &self.working
    }

    /// The state being built, mutable.
    pub fn state_mut(&mut self) -> &mut CommitRecord {
        &mut self.working
    }

    #[inline]
    fn block_range(&self, slot: usize) -> core::ops::Range<usize> {
        let start = HEADER_BYTES + slot * BLOCK_BYTES;
        start..start + BLOCK_BYTES
    }

    /// Slot `slot`.
    #[inline]
    pub fn block(&self, slot: usize) -> &VoxelBlock {
        let r = self.block_range(slot);
        bytemuck::from_bytes(&self.map[r])
    }

    /// Slot `slot`, mutable. Call [`Pool::preserve`] for it first within a transaction.
    #[inline]
    pub fn block_mut(&mut self, slot: usize) -> &mut VoxelBlock {
        let r = self.block_range(slot);
        bytemuck::from_bytes_mut(&mut self.map[r])
    }

    /// The voxels of slot `slot`.
    #[inline]
    pub fn voxels(&self, slot: usize) -> &[Voxel; VOXELS_PER_BLOCK] {
        &self.block(slot).voxels
    }

    fn undo_range(&self, i: usize) -> core::ops::Range<usize> {
        let (_, undo_offset, _) = layout(self.capacity, true);
        let start = undo_offset as usize + i * UNDO_BYTES;
        start..start + UNDO_BYTES
    }

    fn undo_entry(&self, i: usize) -> &UndoEntry {
        let r = self.undo_range(i);
        bytemuck::from_bytes(&self.map[r])
    }

    /// Saves the pre-images of `slots` that belong to the committed map, so that the open
    /// transaction can be undone after a crash. Call before changing them; a slot may be
    /// saved more than once (the oldest image wins on recovery).
    pub fn preserve(&mut self, slots: impl IntoIterator<Item = u32>) {
        if !self.journal {
            return;
        }
        let committed_slots = self.committed.slot_count;
        let before = self.undo_len;
        for slot in slots {
            if slot >= committed_slots || self.undo_len >= self.capacity {
                continue;
            }
            let block = *self.block(slot as usize);
            let r = self.undo_range(self.undo_len);
            let entry: &mut UndoEntry = bytemuck::from_bytes_mut(&mut self.map[r]);
            entry.slot = slot;
            entry.reserved = [0; 3];
            entry.block = block;
            self.undo_len += 1;
        }
        if self.undo_len == before && self.undo_published {
            return;
        }
        std::sync::atomic::fence(Ordering::Release);
        self.undo_count()
            .store(self.undo_len as u32, Ordering::Release);
        if !self.undo_published {
            self.undo_generation()
                .store(self.committed.generation + 1, Ordering::Release);
            self.undo_published = true;
        }
    }

    /// Commits the open transaction: the state of [`Pool::state`] becomes the committed state
    /// (see the module docs); the merges listed in it are cleared for the next transaction.
    pub fn commit(&mut self) {
        let g = self.committed.generation + 1;
        self.working.generation = g;
        let record = self.working;
        self.header_mut().records[(g % 2) as usize] = record;
        std::sync::atomic::fence(Ordering::Release);
        self.committed_generation().store(g, Ordering::Release);
        self.committed = record;
        self.working.merge_count = 0;
        self.working.merges = [[0; 2]; MAX_MERGES_PER_COMMIT];
        self.undo_len = 0;
        self.undo_published = false;
    }

    /// Maps in the pages of slots `slots` now (one system call instead of a page fault per
    /// 4 KiB when they are first written); a hint, errors are ignored.
    pub fn prefault(&self, slots: core::ops::Range<usize>) {
        let end = slots.end.min(self.capacity);
        if slots.start >= end {
            return;
        }
        let start = HEADER_BYTES + slots.start * BLOCK_BYTES;
        let len = (end - slots.start) * BLOCK_BYTES;
        // Align to pages (the advice works on whole pages).
        let page = 4096;
        let a = start / page * page;
        let b = (start + len).div_ceil(page) * page;
        let _ = self
            .map
            .advise_range(memmap2::Advice::PopulateWrite, a, b.min(self.map.len()) - a);
    }

    /// Bytes of the mapping (virtual; pages count only once written).
    pub fn mapped_bytes(&self) -> usize {
        self.map.len()
    }

    /// Removes the pool file (orderly shutdown). The mapping stays valid until drop.
    pub fn remove_file(&self) -> std::io::Result<()> {
        match &self.path {
            Some(p) => std::fs::remove_file(p),
            None => Ok(()),
        }
    }

    /// Simulates a crash for tests: forgets the open transaction's RAM state without
    /// committing; the file keeps whatever was written.
    #[doc(hidden)]
    pub fn abandon(self) {
        drop(self);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_path(tag: &str) -> PathBuf {
        std::env::temp_dir().join(format!("fusion-pool-{tag}-{}.pool", std::process::id()))
    }

    fn fill(pool: &mut Pool, slot: usize, value: f32) {
        let b = pool.block_mut(slot);
        b.block_index = [slot as i32, 0, 0];
        for v in &mut b.voxels {
            v.tsdf_m = value;
            v.weight = 1.0;
        }
    }

    #[test]
    fn committed_state_survives_and_open_transaction_is_undone() {
        let path = temp_path("undo");
        {
            let (mut pool, report) = Pool::open_file(&path, 16, 0.005, 0.02, true).unwrap();
            assert!(!report.recovered);
            // Transaction 1: two new slots.
            fill(&mut pool, 0, 0.1);
            fill(&mut pool, 1, 0.2);
            pool.state_mut().slot_count = 2;
            pool.state_mut().frames_integrated = 1;
            pool.commit();
            // Transaction 2 (never committed): changes slot 1, allocates slot 2.
            pool.preserve([1u32, 2]);
            fill(&mut pool, 1, -0.5);
            fill(&mut pool, 2, 0.7);
            pool.state_mut().slot_count = 3;
            pool.state_mut().frames_integrated = 2;
            pool.abandon();
        }
        let (pool, report) = Pool::open_file(&path, 16, 0.005, 0.02, true).unwrap();
        assert!(report.recovered && report.rolled_back);
        assert_eq!(
            report.rolled_back_blocks, 1,
            "only slot 1 was committed before"
        );
        assert_eq!(pool.state().slot_count, 2);
        assert_eq!(pool.state().frames_integrated, 1);
        assert_eq!(pool.voxels(1)[0].tsdf_m, 0.2);
        assert_eq!(pool.voxels(0)[100].tsdf_m, 0.1);
        // Recovering again changes nothing.
        drop(pool);
        let (pool, report) = Pool::open_file(&path, 16, 0.005, 0.02, true).unwrap();
        assert!(!report.rolled_back);
        assert_eq!(pool.voxels(1)[0].tsdf_m, 0.2);
        pool.remove_file().unwrap();
    }

    #[test]
    fn incompatible_or_fresh() {
        let path = temp_path("compat");
        let (pool, _) = Pool::open_file(&path, 8, 0.005, 0.02, true).unwrap();
        drop(pool);
        let e = Pool::open_file(&path, 8, 0.004, 0.02, true).unwrap_err();
        assert!(e.to_string().contains("incompatible"), "{e}");
        let e = Pool::open_file(&path, 9, 0.005, 0.02, true).unwrap_err();
        assert!(e.to_string().contains("capacity"), "{e}");
        let (pool, report) = Pool::open_file(&path, 9, 0.005, 0.02, false).unwrap();
        assert!(!report.recovered);
        assert_eq!(pool.state().slot_count, 0);
        pool.remove_file().unwrap();
        std::fs::write(&path, b"garbage").unwrap();
        assert!(Pool::open_file(&path, 8, 0.005, 0.02, true).is_err());
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn anonymous_pool_has_no_journal() {
        let mut pool = Pool::anonymous(4, 0.005, 0.02).unwrap();
        assert!(!pool.journaled());
        fill(&mut pool, 3, 1.0);
        pool.preserve([3u32]);
        pool.state_mut().slot_count = 4;
        pool.commit();
        assert_eq!(pool.committed().slot_count, 4);
        assert_eq!(pool.committed().generation, 1);
        assert!(Pool::anonymous(0, 0.005, 0.02).is_err());
    }
}
