//! Block coordinates and the open-addressing hash table that maps them to pool slots.
//!
//! A block key packs the three integer block coordinates into one `u64` (21 bits each,
//! offset by 2^20, so ±1 048 576 blocks: ±42 km at 5 mm voxels). The table is linear probing
//! over a power-of-two array of `(key, value)` pairs, sized once for the pool's capacity at a
//! load factor of at most 1/2, so a lookup touches one or two cache lines and nothing is
//! allocated per frame. Entries are never removed one by one: a map reset clears the table.

/// Offset added to each block coordinate before packing.
const OFFSET: i64 = 1 << 20;
/// Mask of one packed coordinate.
const MASK: u64 = (1 << 21) - 1;
/// The key no block has (marks an empty table entry).
pub const EMPTY_KEY: u64 = u64::MAX;

/// Integer block coordinates (see `shared_types::VoxelBlock::block_index`).
pub type BlockCoord = [i32; 3];

/// Largest absolute block coordinate a key can hold.
pub const MAX_BLOCK_COORD: i32 = (1 << 20) - 1;

/// Packs block coordinates into a key; `None` when a coordinate is out of range.
#[inline]
pub fn pack(c: BlockCoord) -> Option<u64> {
    let mut key = 0u64;
    for &v in &c {
        if v.unsigned_abs() > MAX_BLOCK_COORD as u32 {
            return None;
        }
        key = (key << 21) | ((i64::from(v) + OFFSET) as u64 & MASK);
    }
    Some(key)
}

/// The block coordinates of a key made by [`pack`].
#[inline]
pub fn unpack(key: u64) -> BlockCoord {
    let x = ((key >> 42) & MASK) as i64 - OFFSET;
    let y = ((key >> 21) & MASK) as i64 - OFFSET;
    let z = (key & MASK) as i64 - OFFSET;
    [x as i32, y as i32, z as i32]
}

#[inline]
fn mix(key: u64) -> u64 {
    // Fibonacci hashing after a xor-shift, so that neighbouring blocks spread out.
    (key ^ (key >> 29)).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// An open-addressing hash map from `u64` keys to `u32` values with a fixed capacity.
#[derive(Debug, Clone)]
pub struct U64Map {
    keys: Vec<u64>,
    values: Vec<u32>,
    shift: u32,
    len: usize,
    max_len: usize,
}

impl U64Map {
    /// A map that holds up to `max_len` keys (the table has at least twice as many entries).
    pub fn with_capacity(max_len: usize) -> Self {
        let entries = (max_len.max(8) * 2).next_power_of_two();
        Self {
            keys: vec![EMPTY_KEY; entries],
            values: vec![0; entries],
            shift: 64 - entries.trailing_zeros(),
            len: 0,
            max_len: max_len.max(8),
        }
    }

    /// Number of keys.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the map is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// How many keys it can hold.
    pub fn capacity(&self) -> usize {
        self.max_len
    }

    /// Bytes of the table.
    pub fn memory_bytes(&self) -> usize {
        self.keys.len() * 12
    }

    #[inline]
    fn start(&self, key: u64) -> usize {
        (mix(key) >> self.shift) as usize
    }

    /// The value of `key`.
    #[inline]
    pub fn get(&self, key: u64) -> Option<u32> {
        let mask = self.keys.len() - 1;
        let mut i = self.start(key);
        loop {
            let k = self.keys[i];
            if k == key {
                return Some(self.values[i]);
            }
            if k == EMPTY_KEY {
                return None;
            }
            i = (i + 1) & mask;
        }
    }

    /// The value of `key`, inserting `make()` first when it is absent. `None` when the key is
    /// absent and the map is full, or `make` returns `None`.
    #[inline]
    pub fn get_or_insert_with(
        &mut self,
        key: u64,
        make: impl FnOnce() -> Option<u32>,
    ) -> Option<u32> {
        debug_assert_ne!(key, EMPTY_KEY);
        let mask = self.keys.len() - 1;
        let mut i = self.start(key);
        loop {
            let k = self.keys[i];
            if k == key {
                return Some(self.values[i]);
            }
            if k == EMPTY_KEY {
                if self.len >= self.max_len {
                    return None;
                }
                let v = make()?;
                self.keys[i] = key;
                self.values[i] = v;
                self.len += 1;
                return Some(v);
            }
            i = (i + 1) & mask;
        }
    }

    /// Inserts or replaces; `false` when the map is full.
    pub fn insert(&mut self, key: u64, value: u32) -> bool {
        let mask = self.keys.len() - 1;
        let mut i = self.start(key);
        loop {
            let k = self.keys[i];
            if k == key {
                self.values[i] = value;
                return true;
            }
            if k == EMPTY_KEY {
                if self.len >= self.max_len {
                    return false;
                }
                self.keys[i] = key;
                self.values[i] = value;
                self.len += 1;
                return true;
            }
            i = (i + 1) & mask;
        }
    }

    /// Adds `delta` to the value of `key` (inserting 0 first); `false` when full.
    #[inline]
    pub fn add(&mut self, key: u64, delta: u32) -> bool {
        let mask = self.keys.len() - 1;
        let mut i = self.start(key);
        loop {
            let k = self.keys[i];
            if k == key {
                self.values[i] += delta;
                return true;
            }
            if k == EMPTY_KEY {
                if self.len >= self.max_len {
                    return false;
                }
                self.keys[i] = key;
                self.values[i] = delta;
                self.len += 1;
                return true;
            }
            i = (i + 1) & mask;
        }
    }

    /// Removes every key (the table keeps its size).
    pub fn clear(&mut self) {
        if self.len > 0 {
            self.keys.fill(EMPTY_KEY);
            self.len = 0;
        }
    }

    /// Every `(key, value)`, in table order (not sorted).
    pub fn iter(&self) -> impl Iterator<Item = (u64, u32)> + '_ {
        self.keys
            .iter()
            .zip(&self.values)
            .filter(|(k, _)| **k != EMPTY_KEY)
            .map(|(k, v)| (*k, *v))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pack_round_trips_and_rejects_out_of_range() {
        for c in [
            [0, 0, 0],
            [-1, 2, -3],
            [MAX_BLOCK_COORD, -MAX_BLOCK_COORD, 17],
        ] {
            assert_eq!(unpack(pack(c).unwrap()), c);
        }
        assert!(pack([MAX_BLOCK_COORD + 1, 0, 0]).is_none());
        assert_ne!(pack([0, 0, 1]), pack([0, 1, 0]));
    }

    #[test]
    fn map_inserts_finds_and_fills_up() {
        let mut m = U64Map::with_capacity(100);
        let mut next = 0u32;
        for i in 0..100u64 {
            let key = pack([i as i32 - 50, (i * 7) as i32, -(i as i32)]).unwrap();
            let v = m
                .get_or_insert_with(key, || {
                    next += 1;
                    Some(next - 1)
                })
                .unwrap();
            assert_eq!(v, i as u32);
        }
        assert_eq!(m.len(), 100);
        assert!(m.get_or_insert_with(12345, || Some(0)).is_none(), "full");
        for i in 0..100u64 {
            let key = pack([i as i32 - 50, (i * 7) as i32, -(i as i32)]).unwrap();
            assert_eq!(m.get(key), Some(i as u32));
        }
        assert_eq!(m.get(pack([1000, 0, 0]).unwrap()), None);
        assert!(m.add(pack([-50, 0, 0]).unwrap(), 5));
        assert_eq!(m.get(pack([-50, 0, 0]).unwrap()), Some(5));
        m.clear();
        assert!(m.is_empty());
        assert_eq!(m.get(pack([-50, 0, 0]).unwrap()), None);
    }
}
