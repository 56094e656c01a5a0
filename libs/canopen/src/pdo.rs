//! Process data objects: communication and mapping parameters, packing and unpacking.
//!
//! A PDO is configured in the object dictionary (CiA 301):
//!
//! | object | sub | meaning |
//! | --- | --- | --- |
//! | `0x1400 + n-1` (RPDO n), `0x1800 + n-1` (TPDO n) | 1 | COB-ID (UNSIGNED32); bit 31 set = PDO invalid (off) |
//! | | 2 | transmission type (UNSIGNED8): `1..=240` synchronous, every n-th SYNC; `254`/`255` event-driven |
//! | `0x1600 + n-1` (RPDO n), `0x1A00 + n-1` (TPDO n) | 0 | number of mapped objects (0 = mapping off) |
//! | | 1..=8 | mapping entry: `index << 16 \| subindex << 8 \| bit length` |
//!
//! Mapped objects are packed in mapping order, little-endian, byte-aligned (8, 16 or 32
//! bits each), at most 64 bits per PDO. [`configuration_writes`] gives the SDO downloads a
//! master sends to set a PDO up, in the order CiA 301 requires (disable, clear mapping,
//! write entries, set count, transmission type, enable).

use crate::od::{Access, Address, DataType, ObjectDictionary, Value};
use crate::sdo::AbortCode;

/// COB-ID bit: PDO does not exist / is not valid.
pub const COB_INVALID: u32 = 0x8000_0000;
/// COB-ID bit: no RTR allowed on this PDO.
pub const COB_NO_RTR: u32 = 0x4000_0000;
/// Transmission type: synchronous, every SYNC.
pub const TRANSMISSION_SYNC_EVERY: u8 = 1;

/// A PDO that cannot be packed or unpacked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PdoError {
    /// The frame is shorter than the mapping (CiA 301 EMCY 0x8210).
    #[error("PDO has {got} bytes, its mapping needs {need}")]
    TooShort {
        /// Bytes received.
        got: usize,
        /// Bytes mapped.
        need: usize,
    },
    /// The frame is longer than the mapping (CiA 301 EMCY 0x8220).
    #[error("PDO has {got} bytes, its mapping has only {need}")]
    TooLong {
        /// Bytes received.
        got: usize,
        /// Bytes mapped.
        need: usize,
    },
    /// A mapped object is missing from the dictionary.
    #[error("mapped object {0} does not exist")]
    Missing(Address),
}

/// Whether a PDO is received or transmitted by the node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// RPDO: received by the node.
    Receive,
    /// TPDO: transmitted by the node.
    Transmit,
}

impl Direction {
    /// Index of the communication parameters of PDO `n` (1-based).
    pub fn comm_index(self, n: u8) -> u16 {
        let base = match self {
            Self::Receive => 0x1400,
            Self::Transmit => 0x1800,
        };
        base + u16::from(n.saturating_sub(1))
    }

    /// Index of the mapping parameters of PDO `n` (1-based).
    pub fn map_index(self, n: u8) -> u16 {
        self.comm_index(n) + 0x200
    }
}

/// One mapped object.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MappedObject {
    /// Its address.
    pub addr: Address,
    /// Its type (the bit length is the type's).
    pub ty: DataType,
}

impl MappedObject {
    /// The mapping entry value `index << 16 | sub << 8 | bits`.
    pub fn entry(&self) -> u32 {
        (u32::from(self.addr.index) << 16)
            | (u32::from(self.addr.sub) << 8)
            | u32::from(self.ty.bits())
    }
}

/// The mapping of one PDO: up to 8 objects, at most 64 bits.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct PdoMapping {
    objects: Vec<MappedObject>,
}

/// Decoded values of one PDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoValues {
    len: usize,
    items: [(Address, Value); 8],
}

impl PdoValues {
    /// The values in mapping order.
    pub fn iter(&self) -> impl Iterator<Item = &(Address, Value)> {
        self.items[..self.len].iter()
    }

    /// The value of `addr`, if mapped.
    pub fn get(&self, addr: Address) -> Option<Value> {
        self.iter().find(|(a, _)| *a == addr).map(|(_, v)| *v)
    }
}

impl PdoMapping {
    /// A mapping of `objects`; `None` when they exceed 8 objects or 64 bits.
    pub fn new(objects: &[MappedObject]) -> Option<Self> {
        let bytes: usize = objects.iter().map(|o| o.ty.size()).sum();
        (objects.len() <= 8 && bytes <= 8).then(|| Self {
            objects: objects.to_vec(),
        })
    }

    /// The mapped objects.
    pub fn objects(&self) -> &[MappedObject] {
        &self.objects
    }

    /// Bytes of the PDO.
    pub fn len_bytes(&self) -> usize {
        self.objects.iter().map(|o| o.ty.size()).sum()
    }

    /// Packs the mapped objects' current values from `od` into PDO data.
    pub fn pack(&self, od: &ObjectDictionary) -> Result<([u8; 8], usize), PdoError> {
        let mut data = [0u8; 8];
        let mut at = 0;
        for o in &self.objects {
            let v = od.get(o.addr).ok_or(PdoError::Missing(o.addr))?;
            let (b, _) = Value::from_raw(o.ty, v.raw()).to_le_bytes();
            data[at..at + o.ty.size()].copy_from_slice(&b[..o.ty.size()]);
            at += o.ty.size();
        }
        Ok((data, at))
    }

    /// Packs explicit values (a master building an RPDO), in mapping order.
    pub fn pack_values(&self, values: &[Value]) -> ([u8; 8], usize) {
        let mut data = [0u8; 8];
        let mut at = 0;
        for (o, v) in self.objects.iter().zip(values) {
            let (b, _) = Value::from_raw(o.ty, v.raw()).to_le_bytes();
            data[at..at + o.ty.size()].copy_from_slice(&b[..o.ty.size()]);
            at += o.ty.size();
        }
        (data, at)
    }

    /// Decodes PDO data; its length must equal the mapping's.
    pub fn decode(&self, data: &[u8]) -> Result<PdoValues, PdoError> {
        let need = self.len_bytes();
        if data.len() < need {
            return Err(PdoError::TooShort {
                got: data.len(),
                need,
            });
        }
        if data.len() > need {
            return Err(PdoError::TooLong {
                got: data.len(),
                need,
            });
        }
        let mut out = PdoValues {
            len: self.objects.len(),
            items: [(Address::new(0, 0), Value::u8(0)); 8],
        };
        let mut at = 0;
        for (i, o) in self.objects.iter().enumerate() {
            let n = o.ty.size();
            let v = Value::from_le_bytes(o.ty, &data[at..at + n]).expect("length checked");
            out.items[i] = (o.addr, v);
            at += n;
        }
        Ok(out)
    }

    /// Decodes PDO data and writes the values into `od` (a node receiving an RPDO).
    pub fn unpack(&self, data: &[u8], od: &mut ObjectDictionary) -> Result<(), PdoError> {
        let values = self.decode(data)?;
        for (addr, v) in values.iter() {
            od.set_raw(*addr, v.raw())
                .map_err(|_| PdoError::Missing(*addr))?;
        }
        Ok(())
    }
}

/// A PDO's configuration: COB-ID, transmission type and mapping.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PdoConfig {
    /// COB-ID (11-bit).
    pub cob_id: u16,
    /// Transmission type.
    pub transmission_type: u8,
    /// Mapping.
    pub mapping: PdoMapping,
}

/// The SDO downloads that configure PDO `n` of `direction` on a node, in CiA 301 order.
pub fn configuration_writes(
    direction: Direction,
    n: u8,
    config: &PdoConfig,
) -> Vec<(Address, Value)> {
    let comm = direction.comm_index(n);
    let map = direction.map_index(n);
    let cob = u32::from(config.cob_id);
    let mut w = vec![
        (Address::new(comm, 1), Value::u32(cob | COB_INVALID)),
        (Address::new(map, 0), Value::u8(0)),
    ];
    for (i, o) in config.mapping.objects().iter().enumerate() {
        w.push((Address::new(map, i as u8 + 1), Value::u32(o.entry())));
    }
    w.push((
        Address::new(map, 0),
        Value::u8(config.mapping.objects().len() as u8),
    ));
    w.push((Address::new(comm, 2), Value::u8(config.transmission_type)));
    w.push((Address::new(comm, 1), Value::u32(cob)));
    w
}

/// Adds the communication and mapping entries of PDO `n` to a node's dictionary with the
/// given initial configuration (`None`: PDO invalid, empty mapping).
pub fn insert_pdo_entries(
    od: &mut ObjectDictionary,
    direction: Direction,
    n: u8,
    default_cob: u16,
    initial: Option<&PdoConfig>,
) {
    let comm = direction.comm_index(n);
    let map = direction.map_index(n);
    let cob = match initial {
        Some(c) => u32::from(c.cob_id),
        None => u32::from(default_cob) | COB_INVALID,
    };
    od.insert(Address::new(comm, 0), Access::Ro, Value::u8(2), false);
    od.insert(Address::new(comm, 1), Access::Rw, Value::u32(cob), false);
    let tt = initial.map_or(TRANSMISSION_SYNC_EVERY, |c| c.transmission_type);
    od.insert(Address::new(comm, 2), Access::Rw, Value::u8(tt), false);
    let objects = initial.map_or(&[][..], |c| c.mapping.objects());
    od.insert(
        Address::new(map, 0),
        Access::Rw,
        Value::u8(objects.len() as u8),
        false,
    );
    for sub in 1..=8u8 {
        let entry = objects.get(usize::from(sub - 1)).map_or(0, |o| o.entry());
        od.insert(Address::new(map, sub), Access::Rw, Value::u32(entry), false);
    }
}

/// Checks an SDO write to the communication or mapping parameters of a PDO against the
/// CiA 301 rules, before the node stores it. `Ok(false)`: not a PDO parameter.
pub fn check_parameter_write(
    od: &ObjectDictionary,
    addr: Address,
    bytes: &[u8],
) -> Result<bool, AbortCode> {
    let (direction, n, is_map) = match addr.index {
        0x1400..=0x1403 => (Direction::Receive, (addr.index - 0x1400) as u8 + 1, false),
        0x1800..=0x1803 => (Direction::Transmit, (addr.index - 0x1800) as u8 + 1, false),
        0x1600..=0x1603 => (Direction::Receive, (addr.index - 0x1600) as u8 + 1, true),
        0x1A00..=0x1A03 => (Direction::Transmit, (addr.index - 0x1A00) as u8 + 1, true),
        _ => return Ok(false),
    };
    let Some(entry) = od.entry(addr) else {
        return Err(if od.entry(Address::new(addr.index, 0)).is_some() {
            AbortCode::NoSuchSubindex
        } else {
            AbortCode::NoSuchObject
        });
    };
    let value = Value::from_le_bytes(entry.value.ty, bytes)?;
    let comm_cob = od.get_raw(Address::new(direction.comm_index(n), 1));
    let pdo_valid = comm_cob & COB_INVALID == 0;
    if !is_map {
        if addr.sub == 1 && pdo_valid && value.raw() & COB_INVALID == 0 && value.raw() != comm_cob {
            // The COB-ID of a valid PDO may only change by disabling it first.
            return Err(AbortCode::InvalidValue);
        }
        if addr.sub == 2 && !(1..=240).contains(&value.raw()) && value.raw() < 254 {
            return Err(AbortCode::InvalidValue);
        }
        return Ok(true);
    }
    if pdo_valid {
        return Err(AbortCode::DeviceState);
    }
    let map = direction.map_index(n);
    let count = od.get_raw(Address::new(map, 0));
    if addr.sub == 0 {
        let k = value.raw();
        if k > 8 {
            return Err(AbortCode::InvalidValue);
        }
        let mut bits = 0u32;
        for sub in 1..=k as u8 {
            let e = od.get_raw(Address::new(map, sub));
            check_mappable(od, e)?;
            bits += e & 0xFF;
        }
        if bits > 64 {
            return Err(AbortCode::MappingTooLong);
        }
        return Ok(true);
    }
    if count != 0 {
        // Entries may only change while the mapping is off (sub 0 = 0).
        return Err(AbortCode::DeviceState);
    }
    if value.raw() != 0 {
        check_mappable(od, value.raw())?;
    }
    Ok(true)
}

fn check_mappable(od: &ObjectDictionary, entry: u32) -> Result<(), AbortCode> {
    let addr = Address::new((entry >> 16) as u16, (entry >> 8) as u8);
    let bits = (entry & 0xFF) as u8;
    match od.entry(addr) {
        Some(e) if e.pdo_mappable && e.value.ty.bits() == bits => Ok(()),
        Some(e) if e.pdo_mappable => Err(AbortCode::LengthMismatch),
        _ => Err(AbortCode::NotMappable),
    }
}

/// Reads PDO `n`'s configuration from a node's dictionary; `None` when the PDO is invalid
/// or its mapping empty or inconsistent.
pub fn read_config(od: &ObjectDictionary, direction: Direction, n: u8) -> Option<PdoConfig> {
    let comm = direction.comm_index(n);
    let map = direction.map_index(n);
    let cob = od.get(Address::new(comm, 1))?.raw();
    if cob & COB_INVALID != 0 {
        return None;
    }
    let count = od.get_raw(Address::new(map, 0));
    if count == 0 || count > 8 {
        return None;
    }
    let mut objects = Vec::with_capacity(count as usize);
    for sub in 1..=count as u8 {
        let e = od.get_raw(Address::new(map, sub));
        let addr = Address::new((e >> 16) as u16, (e >> 8) as u8);
        let ty = od.entry(addr)?.value.ty;
        if ty.bits() != (e & 0xFF) as u8 {
            return None;
        }
        objects.push(MappedObject { addr, ty });
    }
    Some(PdoConfig {
        cob_id: (cob & 0x7FF) as u16,
        transmission_type: od.get_raw(Address::new(comm, 2)) as u8,
        mapping: PdoMapping::new(&objects)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sdo::SdoHandler;

    const CW: Address = Address::new(0x6040, 0);
    const TARGET: Address = Address::new(0x607A, 0);
    const SW: Address = Address::new(0x6041, 0);
    const POS: Address = Address::new(0x6064, 0);

    fn node_od() -> ObjectDictionary {
        let mut od = ObjectDictionary::new();
        od.insert(CW, Access::Rw, Value::u16(0), true);
        od.insert(TARGET, Access::Rw, Value::i32(0), true);
        od.insert(SW, Access::Ro, Value::u16(0x0237), true);
        od.insert(POS, Access::Ro, Value::i32(-5), true);
        od.insert(Address::new(0x1017, 0), Access::Rw, Value::u16(0), false);
        insert_pdo_entries(&mut od, Direction::Receive, 1, 0x201, None);
        insert_pdo_entries(&mut od, Direction::Transmit, 1, 0x181, None);
        od
    }

    fn rpdo1() -> PdoConfig {
        PdoConfig {
            cob_id: 0x201,
            transmission_type: 1,
            mapping: PdoMapping::new(&[
                MappedObject {
                    addr: CW,
                    ty: DataType::U16,
                },
                MappedObject {
                    addr: TARGET,
                    ty: DataType::I32,
                },
            ])
            .unwrap(),
        }
    }

    /// A node that checks PDO parameter writes like a real one would.
    struct Node(ObjectDictionary);
    impl SdoHandler for Node {
        fn sdo_read(&mut self, addr: Address) -> Result<Value, AbortCode> {
            self.0.sdo_read(addr)
        }
        fn sdo_write(&mut self, addr: Address, bytes: &[u8]) -> Result<(), AbortCode> {
            check_parameter_write(&self.0, addr, bytes)?;
            self.0.sdo_write(addr, bytes).map(|_| ())
        }
    }

    #[test]
    fn configuration_sequence_is_accepted_and_read_back() {
        let mut node = Node(node_od());
        let writes = configuration_writes(Direction::Receive, 1, &rpdo1());
        assert_eq!(writes.len(), 7);
        assert_eq!(writes[2].1.raw(), 0x6040_0010);
        assert_eq!(writes[3].1.raw(), 0x607A_0020);
        for (addr, v) in &writes {
            let (b, n) = v.to_le_bytes();
            node.sdo_write(*addr, &b[..n])
                .unwrap_or_else(|e| panic!("{addr}: {e}"));
        }
        assert_eq!(read_config(&node.0, Direction::Receive, 1), Some(rpdo1()));
        assert_eq!(
            read_config(&node.0, Direction::Transmit, 1),
            None,
            "still invalid"
        );
    }

    #[test]
    fn parameter_writes_follow_cia301_rules() {
        let mut node = Node(node_od());
        for (addr, v) in configuration_writes(Direction::Receive, 1, &rpdo1()) {
            let (b, n) = v.to_le_bytes();
            node.sdo_write(addr, &b[..n]).unwrap();
        }
        let w = |node: &mut Node, index: u16, sub: u8, v: Value| {
            let (b, n) = v.to_le_bytes();
            node.sdo_write(Address::new(index, sub), &b[..n])
        };
        // Mapping of a valid PDO cannot change.
        assert_eq!(
            w(&mut node, 0x1600, 0, Value::u8(0)),
            Err(AbortCode::DeviceState)
        );
        // Nor its COB-ID, except by disabling it.
        assert_eq!(
            w(&mut node, 0x1400, 1, Value::u32(0x301)),
            Err(AbortCode::InvalidValue)
        );
        w(&mut node, 0x1400, 1, Value::u32(0x201 | COB_INVALID)).unwrap();
        // Entries only while sub 0 is 0.
        assert_eq!(
            w(&mut node, 0x1600, 1, Value::u32(0x6041_0010)),
            Err(AbortCode::DeviceState)
        );
        w(&mut node, 0x1600, 0, Value::u8(0)).unwrap();
        // Unmappable object, wrong length, too many bits.
        assert_eq!(
            w(&mut node, 0x1600, 1, Value::u32(0x1017_0010)),
            Err(AbortCode::NotMappable)
        );
        assert_eq!(
            w(&mut node, 0x1600, 1, Value::u32(0x607A_0010)),
            Err(AbortCode::LengthMismatch)
        );
        for sub in 1..=3 {
            w(&mut node, 0x1600, sub, Value::u32(0x607A_0020)).unwrap();
        }
        assert_eq!(
            w(&mut node, 0x1600, 0, Value::u8(3)),
            Err(AbortCode::MappingTooLong)
        );
        assert_eq!(
            w(&mut node, 0x1400, 2, Value::u8(250)),
            Err(AbortCode::InvalidValue)
        );
    }

    #[test]
    fn pack_and_unpack_little_endian() {
        let mut od = node_od();
        let tpdo = PdoMapping::new(&[
            MappedObject {
                addr: SW,
                ty: DataType::U16,
            },
            MappedObject {
                addr: POS,
                ty: DataType::I32,
            },
        ])
        .unwrap();
        let (data, n) = tpdo.pack(&od).unwrap();
        assert_eq!(&data[..n], &[0x37, 0x02, 0xFB, 0xFF, 0xFF, 0xFF]);
        let values = tpdo.decode(&data[..n]).unwrap();
        assert_eq!(values.get(POS).unwrap().as_i64(), -5);
        assert_eq!(values.get(SW).unwrap().raw(), 0x0237);
        assert_eq!(
            tpdo.decode(&data[..5]),
            Err(PdoError::TooShort { got: 5, need: 6 })
        );
        assert_eq!(
            tpdo.decode(&data[..7]),
            Err(PdoError::TooLong { got: 7, need: 6 })
        );
        let r = rpdo1();
        let (d, n) = r.mapping.pack_values(&[Value::u16(0x0F), Value::i32(1000)]);
        r.mapping.unpack(&d[..n], &mut od).unwrap();
        assert_eq!(od.get_raw(CW), 0x0F);
        assert_eq!(od.get_i64(TARGET), 1000);
        assert!(
            PdoMapping::new(
                &[MappedObject {
                    addr: POS,
                    ty: DataType::I32
                }; 3]
            )
            .is_none()
        );
    }
}
