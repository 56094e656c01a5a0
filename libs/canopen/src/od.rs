//! A small object dictionary: typed entries addressed by (index, subindex).
//!
//! Only the scalar types an expedited SDO transfer can carry (at most 4 bytes) exist here.
//! Values are stored as `u32` bit patterns in their type's width and travel little-endian.

use std::collections::BTreeMap;

use crate::sdo::AbortCode;

/// The object dictionary address of an entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Address {
    /// Index, e.g. `0x6040`.
    pub index: u16,
    /// Subindex.
    pub sub: u8,
}

impl Address {
    /// `(index, sub)`.
    pub const fn new(index: u16, sub: u8) -> Self {
        Self { index, sub }
    }
}

impl core::fmt::Display for Address {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:04X}:{:02X}", self.index, self.sub)
    }
}

/// A CiA 301 scalar data type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    /// UNSIGNED8.
    U8,
    /// INTEGER8.
    I8,
    /// UNSIGNED16.
    U16,
    /// INTEGER16.
    I16,
    /// UNSIGNED32.
    U32,
    /// INTEGER32.
    I32,
}

impl DataType {
    /// Size in bytes.
    pub fn size(self) -> usize {
        match self {
            Self::U8 | Self::I8 => 1,
            Self::U16 | Self::I16 => 2,
            Self::U32 | Self::I32 => 4,
        }
    }

    /// Size in bits (as PDO mapping entries give it).
    pub fn bits(self) -> u8 {
        (self.size() * 8) as u8
    }

    fn signed(self) -> bool {
        matches!(self, Self::I8 | Self::I16 | Self::I32)
    }
}

/// Access rights of an entry over SDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Read only.
    Ro,
    /// Write only.
    Wo,
    /// Read and write.
    Rw,
}

/// A typed value, held as the raw bits of its width.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Value {
    /// The type.
    pub ty: DataType,
    raw: u32,
}

impl Value {
    /// A value of type `ty` from the low bits of `raw`.
    pub fn from_raw(ty: DataType, raw: u32) -> Self {
        let mask = if ty.size() == 4 {
            u32::MAX
        } else {
            (1u32 << (ty.size() * 8)) - 1
        };
        Self {
            ty,
            raw: raw & mask,
        }
    }

    /// UNSIGNED8.
    pub fn u8(v: u8) -> Self {
        Self::from_raw(DataType::U8, v.into())
    }
    /// INTEGER8.
    pub fn i8(v: i8) -> Self {
        Self::from_raw(DataType::I8, v as u8 as u32)
    }
    /// UNSIGNED16.
    pub fn u16(v: u16) -> Self {
        Self::from_raw(DataType::U16, v.into())
    }
    /// INTEGER16.
    pub fn i16(v: i16) -> Self {
        Self::from_raw(DataType::I16, v as u16 as u32)
    }
    /// UNSIGNED32.
    pub fn u32(v: u32) -> Self {
        Self::from_raw(DataType::U32, v)
    }
    /// INTEGER32.
    pub fn i32(v: i32) -> Self {
        Self::from_raw(DataType::I32, v as u32)
    }

    /// The raw bits (zero-extended).
    pub fn raw(&self) -> u32 {
        self.raw
    }

    /// The value as a signed number (sign-extended for signed types).
    pub fn as_i64(&self) -> i64 {
        if !self.ty.signed() {
            return i64::from(self.raw);
        }
        let shift = 32 - self.ty.size() * 8;
        i64::from(((self.raw << shift) as i32) >> shift)
    }

    /// Little-endian bytes, `ty.size()` of them.
    pub fn to_le_bytes(&self) -> ([u8; 4], usize) {
        (self.raw.to_le_bytes(), self.ty.size())
    }

    /// A value of type `ty` from exactly `ty.size()` little-endian bytes.
    pub fn from_le_bytes(ty: DataType, bytes: &[u8]) -> Result<Self, AbortCode> {
        if bytes.len() != ty.size() {
            return Err(if bytes.len() > ty.size() {
                AbortCode::LengthTooHigh
            } else {
                AbortCode::LengthTooLow
            });
        }
        let mut b = [0u8; 4];
        b[..bytes.len()].copy_from_slice(bytes);
        Ok(Self::from_raw(ty, u32::from_le_bytes(b)))
    }
}

/// One entry of the dictionary.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Entry {
    /// Access over SDO.
    pub access: Access,
    /// Current value (its type is the entry's type).
    pub value: Value,
    /// Whether the entry may be mapped into a PDO.
    pub pdo_mappable: bool,
}

/// The object dictionary of one node.
#[derive(Debug, Clone, Default)]
pub struct ObjectDictionary {
    entries: BTreeMap<Address, Entry>,
}

impl ObjectDictionary {
    /// An empty dictionary.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds (or replaces) an entry.
    pub fn insert(&mut self, addr: Address, access: Access, value: Value, pdo_mappable: bool) {
        self.entries.insert(
            addr,
            Entry {
                access,
                value,
                pdo_mappable,
            },
        );
    }

    /// Every entry in address order.
    pub fn iter(&self) -> impl Iterator<Item = (Address, &Entry)> {
        self.entries.iter().map(|(a, e)| (*a, e))
    }

    /// The entry at `addr`.
    pub fn entry(&self, addr: Address) -> Option<&Entry> {
        self.entries.get(&addr)
    }

    /// The value at `addr`.
    pub fn get(&self, addr: Address) -> Option<Value> {
        self.entries.get(&addr).map(|e| e.value)
    }

    /// The value at `addr` as a signed number (0 when absent).
    pub fn get_i64(&self, addr: Address) -> i64 {
        self.get(addr).map_or(0, |v| v.as_i64())
    }

    /// The raw bits at `addr` (0 when absent).
    pub fn get_raw(&self, addr: Address) -> u32 {
        self.get(addr).map_or(0, |v| v.raw())
    }

    /// Sets the value of an existing entry from the application (no access check); the
    /// raw bits are truncated to the entry's width.
    pub fn set_raw(&mut self, addr: Address, raw: u32) -> Result<(), AbortCode> {
        let missing = missing(self, addr);
        let e = self.entries.get_mut(&addr).ok_or(missing)?;
        e.value = Value::from_raw(e.value.ty, raw);
        Ok(())
    }

    /// An SDO read (upload) of `addr`.
    pub fn sdo_read(&self, addr: Address) -> Result<Value, AbortCode> {
        let e = self.entries.get(&addr).ok_or(missing(self, addr))?;
        if e.access == Access::Wo {
            return Err(AbortCode::WriteOnly);
        }
        Ok(e.value)
    }

    /// An SDO write (download) of `bytes` to `addr`; the length must match the type.
    pub fn sdo_write(&mut self, addr: Address, bytes: &[u8]) -> Result<Value, AbortCode> {
        let missing = missing(self, addr);
        let e = self.entries.get_mut(&addr).ok_or(missing)?;
        if e.access == Access::Ro {
            return Err(AbortCode::ReadOnly);
        }
        let v = Value::from_le_bytes(e.value.ty, bytes)?;
        e.value = v;
        Ok(v)
    }
}

/// The abort code for a missing entry: no such object, or no such subindex of it.
fn missing(od: &ObjectDictionary, addr: Address) -> AbortCode {
    let any_sub = od
        .entries
        .range(Address::new(addr.index, 0)..=Address::new(addr.index, 0xFF))
        .next()
        .is_some();
    if any_sub {
        AbortCode::NoSuchSubindex
    } else {
        AbortCode::NoSuchObject
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_sign_extend_and_truncate() {
        assert_eq!(Value::i8(-2).as_i64(), -2);
        assert_eq!(Value::i16(-300).as_i64(), -300);
        assert_eq!(Value::i32(i32::MIN).as_i64(), i64::from(i32::MIN));
        assert_eq!(Value::u16(0xFFFF).as_i64(), 0xFFFF);
        assert_eq!(Value::from_raw(DataType::U8, 0x1FF).raw(), 0xFF);
        let (b, n) = Value::i16(-2).to_le_bytes();
        assert_eq!(&b[..n], &[0xFE, 0xFF]);
        assert_eq!(
            Value::from_le_bytes(DataType::I16, &[0xFE, 0xFF]).unwrap(),
            Value::i16(-2)
        );
        assert_eq!(
            Value::from_le_bytes(DataType::U16, &[1]),
            Err(AbortCode::LengthTooLow)
        );
        assert_eq!(
            Value::from_le_bytes(DataType::U16, &[1, 2, 3]),
            Err(AbortCode::LengthTooHigh)
        );
    }

    #[test]
    fn access_rules_and_missing_entries() {
        let mut od = ObjectDictionary::new();
        od.insert(Address::new(0x6041, 0), Access::Ro, Value::u16(0x40), true);
        od.insert(Address::new(0x6040, 0), Access::Wo, Value::u16(0), true);
        od.insert(Address::new(0x1A00, 1), Access::Rw, Value::u32(0), false);
        assert_eq!(
            od.sdo_write(Address::new(0x6041, 0), &[0, 0]),
            Err(AbortCode::ReadOnly)
        );
        assert_eq!(
            od.sdo_read(Address::new(0x6040, 0)),
            Err(AbortCode::WriteOnly)
        );
        assert_eq!(
            od.sdo_read(Address::new(0x1A00, 2)),
            Err(AbortCode::NoSuchSubindex)
        );
        assert_eq!(
            od.sdo_read(Address::new(0x2000, 0)),
            Err(AbortCode::NoSuchObject)
        );
        od.sdo_write(Address::new(0x1A00, 1), &0x6064_0020u32.to_le_bytes())
            .unwrap();
        assert_eq!(od.get_raw(Address::new(0x1A00, 1)), 0x6064_0020);
        od.set_raw(Address::new(0x6041, 0), 0x1_0027).unwrap();
        assert_eq!(od.get_raw(Address::new(0x6041, 0)), 0x0027);
        assert_eq!(Address::new(0x607A, 0).to_string(), "607A:00");
    }
}
