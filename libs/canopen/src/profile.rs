//! The project's use of CiA 301/402: the objects every drive has, the PDO plan from the
//! config (`[[pdo.rpdo]]`, `[[pdo.tpdo]]`), the power-up dictionary of a drive and the SDO
//! writes of the driver's bring-up. Both `arm_driver` and `joint_sim` build on this, so
//! master and simulated slave agree on every object by construction, and the simulated
//! slave still checks every SDO write like a real drive.

use serde::Deserialize;

use crate::cia402;
use crate::config::{Axis, NetworkConfigError};
use crate::od::{Access, Address, DataType, ObjectDictionary, Value};
use crate::pdo::{self, Direction, MappedObject, PdoConfig, PdoMapping};

/// Device type (RO, UNSIGNED32): CiA 402 servo drive.
pub const DEVICE_TYPE: Address = Address::new(0x1000, 0);
/// Error register (RO, UNSIGNED8).
pub const ERROR_REGISTER: Address = Address::new(0x1001, 0);
/// Producer heartbeat time (RW, UNSIGNED16, ms).
pub const HEARTBEAT_TIME: Address = Address::new(0x1017, 0);
/// Identity: vendor id (RO, UNSIGNED32).
pub const VENDOR_ID: Address = Address::new(0x1018, 1);
/// Identity: product code (RO, UNSIGNED32).
pub const PRODUCT_CODE: Address = Address::new(0x1018, 2);
/// Software position limit: minimum (RW, INTEGER32, counts).
pub const SOFTWARE_LIMIT_MIN: Address = Address::new(0x607D, 1);
/// Software position limit: maximum (RW, INTEGER32, counts).
pub const SOFTWARE_LIMIT_MAX: Address = Address::new(0x607D, 2);
/// Interpolation time period index (RW, INTEGER8; the period is sub 1 × 10^index s).
pub const INTERPOLATION_INDEX: Address = Address::new(0x60C2, 2);

/// Device type value: CiA 402, servo drive.
pub const DEVICE_TYPE_SERVO: u32 = 0x0002_0192;

/// Every object of a drive: address, type, access, PDO-mappable, name.
pub const OBJECTS: &[(Address, DataType, Access, bool, &str)] = &[
    (DEVICE_TYPE, DataType::U32, Access::Ro, false, "device type"),
    (
        ERROR_REGISTER,
        DataType::U8,
        Access::Ro,
        true,
        "error register",
    ),
    (
        HEARTBEAT_TIME,
        DataType::U16,
        Access::Rw,
        false,
        "producer heartbeat time, ms",
    ),
    (VENDOR_ID, DataType::U32, Access::Ro, false, "vendor id"),
    (
        PRODUCT_CODE,
        DataType::U32,
        Access::Ro,
        false,
        "product code",
    ),
    (
        cia402::CONTROLWORD,
        DataType::U16,
        Access::Rw,
        true,
        "controlword",
    ),
    (
        cia402::STATUSWORD,
        DataType::U16,
        Access::Ro,
        true,
        "statusword",
    ),
    (
        cia402::QUICK_STOP_OPTION,
        DataType::I16,
        Access::Rw,
        false,
        "quick stop option code",
    ),
    (
        cia402::MODES_OF_OPERATION,
        DataType::I8,
        Access::Rw,
        true,
        "modes of operation",
    ),
    (
        cia402::MODES_OF_OPERATION_DISPLAY,
        DataType::I8,
        Access::Ro,
        true,
        "modes of operation display",
    ),
    (
        cia402::POSITION_ACTUAL,
        DataType::I32,
        Access::Ro,
        true,
        "position actual value, counts",
    ),
    (
        cia402::FOLLOWING_ERROR_WINDOW,
        DataType::U32,
        Access::Rw,
        false,
        "following error window, counts",
    ),
    (
        cia402::FOLLOWING_ERROR_TIMEOUT,
        DataType::U16,
        Access::Rw,
        false,
        "following error time out, ms",
    ),
    (
        cia402::VELOCITY_ACTUAL,
        DataType::I32,
        Access::Ro,
        true,
        "velocity actual value, counts/s",
    ),
    (
        cia402::TORQUE_ACTUAL,
        DataType::I16,
        Access::Ro,
        true,
        "torque actual value, per mille of rated",
    ),
    (
        cia402::TARGET_POSITION,
        DataType::I32,
        Access::Rw,
        true,
        "target position, counts",
    ),
    (
        SOFTWARE_LIMIT_MIN,
        DataType::I32,
        Access::Rw,
        false,
        "software position limit min, counts",
    ),
    (
        SOFTWARE_LIMIT_MAX,
        DataType::I32,
        Access::Rw,
        false,
        "software position limit max, counts",
    ),
    (
        cia402::QUICK_STOP_DECELERATION,
        DataType::U32,
        Access::Rw,
        false,
        "quick stop deceleration, counts/s^2",
    ),
    (
        cia402::INTERPOLATION_PERIOD,
        DataType::U8,
        Access::Rw,
        false,
        "interpolation time period value",
    ),
    (
        INTERPOLATION_INDEX,
        DataType::I8,
        Access::Rw,
        false,
        "interpolation time index (10^x s)",
    ),
];

/// The type of a known object.
pub fn object_type(addr: Address) -> Option<DataType> {
    OBJECTS.iter().find(|o| o.0 == addr).map(|o| o.1)
}

/// Parses `"6040:00"` (hex index, hex subindex; an optional `0x`) into an address.
pub fn parse_address(s: &str) -> Option<Address> {
    let (i, sub) = s.split_once(':')?;
    let i = i.trim().trim_start_matches("0x");
    let sub = sub.trim().trim_start_matches("0x");
    Some(Address::new(
        u16::from_str_radix(i, 16).ok()?,
        u8::from_str_radix(sub, 16).ok()?,
    ))
}

/// `[[pdo.rpdo]]` / `[[pdo.tpdo]]`: one PDO of every drive.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PdoSpec {
    /// COB-ID base; the drive's COB-ID is `cob_id_base + node id`.
    pub cob_id_base: u16,
    /// Mapped objects, `"index:sub"` in hex, e.g. `"607A:00"`.
    pub objects: Vec<String>,
    /// Transmission type: synchronous, every n-th SYNC (1..=240).
    #[serde(default = "one")]
    pub every_n_sync: u8,
}

fn one() -> u8 {
    1
}

/// `[pdo]`: the PDO plan of every drive.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PdoSection {
    /// RPDOs 1.. (master → drive).
    pub rpdo: Vec<PdoSpec>,
    /// TPDOs 1.. (drive → master).
    pub tpdo: Vec<PdoSpec>,
}

impl Default for PdoSection {
    fn default() -> Self {
        let spec = |base: u16, objects: &[&str]| PdoSpec {
            cob_id_base: base,
            objects: objects.iter().map(|s| s.to_string()).collect(),
            every_n_sync: 1,
        };
        Self {
            rpdo: vec![spec(0x200, &["6040:00", "607A:00"])],
            tpdo: vec![
                spec(0x180, &["6041:00", "6064:00"]),
                spec(0x280, &["606C:00", "6077:00"]),
            ],
        }
    }
}

/// One PDO of the plan, for every node.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedPdo {
    /// PDO number, 1-based.
    pub number: u8,
    /// COB-ID base.
    pub cob_id_base: u16,
    /// Transmission type.
    pub transmission_type: u8,
    /// The mapping.
    pub mapping: PdoMapping,
}

impl PlannedPdo {
    /// The configuration of this PDO on `node`.
    pub fn for_node(&self, node: u8) -> PdoConfig {
        PdoConfig {
            cob_id: self.cob_id_base + u16::from(node),
            transmission_type: self.transmission_type,
            mapping: self.mapping.clone(),
        }
    }
}

/// The validated PDO plan.
#[derive(Debug, Clone, PartialEq)]
pub struct PdoPlan {
    /// RPDOs.
    pub rpdos: Vec<PlannedPdo>,
    /// TPDOs.
    pub tpdos: Vec<PlannedPdo>,
}

impl PdoSection {
    /// Checks the plan: known mappable objects, at most 64 bits and 4 PDOs each way,
    /// distinct COB-ID bases, the RPDOs carry controlword and target position, the TPDOs
    /// statusword and position actual value.
    pub fn validate(&self) -> Result<PdoPlan, NetworkConfigError> {
        let e = |key: String, message: String| NetworkConfigError { key, message };
        let mut plan = PdoPlan {
            rpdos: Vec::new(),
            tpdos: Vec::new(),
        };
        let mut bases = Vec::new();
        for (kind, list) in [("rpdo", &self.rpdo), ("tpdo", &self.tpdo)] {
            if list.is_empty() || list.len() > 4 {
                return Err(e(format!("pdo.{kind}"), "expected 1 to 4 PDOs".into()));
            }
            for (i, spec) in list.iter().enumerate() {
                let key = |f: &str| format!("pdo.{kind}[{i}].{f}");
                let mut objects = Vec::new();
                for s in &spec.objects {
                    let addr = parse_address(s).ok_or_else(|| {
                        e(
                            key("objects"),
                            format!("expected \"index:sub\" in hex, found {s:?}"),
                        )
                    })?;
                    let known = OBJECTS.iter().find(|o| o.0 == addr && o.3).ok_or_else(|| {
                        e(
                            key("objects"),
                            format!("{addr} is not a PDO-mappable object of the drives"),
                        )
                    })?;
                    objects.push(MappedObject { addr, ty: known.1 });
                }
                let mapping = PdoMapping::new(&objects).ok_or_else(|| {
                    e(
                        key("objects"),
                        "expected at most 8 objects and 64 bits".into(),
                    )
                })?;
                if objects.is_empty() {
                    return Err(e(key("objects"), "expected at least one object".into()));
                }
                if !(1..=240).contains(&spec.every_n_sync) {
                    return Err(e(key("every_n_sync"), "expected 1..=240".into()));
                }
                if spec.cob_id_base & 0x7F != 0
                    || spec.cob_id_base < 0x180
                    || spec.cob_id_base > 0x500
                {
                    return Err(e(
                        key("cob_id_base"),
                        format!(
                            "expected a multiple of 0x80 in 0x180..=0x500, found {:#x}",
                            spec.cob_id_base
                        ),
                    ));
                }
                if bases.contains(&spec.cob_id_base) {
                    return Err(e(
                        key("cob_id_base"),
                        format!("{:#x} is used twice", spec.cob_id_base),
                    ));
                }
                bases.push(spec.cob_id_base);
                let planned = PlannedPdo {
                    number: i as u8 + 1,
                    cob_id_base: spec.cob_id_base,
                    transmission_type: spec.every_n_sync,
                    mapping,
                };
                if kind == "rpdo" {
                    plan.rpdos.push(planned);
                } else {
                    plan.tpdos.push(planned);
                }
            }
        }
        let has = |list: &[PlannedPdo], a: Address| {
            list.iter()
                .any(|p| p.mapping.objects().iter().any(|o| o.addr == a))
        };
        for (list, kind, a) in [
            (&plan.rpdos, "rpdo", cia402::CONTROLWORD),
            (&plan.rpdos, "rpdo", cia402::TARGET_POSITION),
            (&plan.tpdos, "tpdo", cia402::STATUSWORD),
            (&plan.tpdos, "tpdo", cia402::POSITION_ACTUAL),
        ] {
            if !has(list, a) {
                return Err(e(
                    format!("pdo.{kind}"),
                    format!("expected object {a} to be mapped"),
                ));
            }
        }
        Ok(plan)
    }
}

/// The interpolation period of CSP as 0x60C2 (value, index): units of 100 µs.
pub fn interpolation_period(sync_period: std::time::Duration) -> (u8, i8) {
    ((sync_period.as_micros() / 100).clamp(1, 255) as u8, -4)
}

/// The object dictionary of a drive at power-up (what `joint_sim` runs): every object of
/// [`OBJECTS`], limits from `axis`, CiA 402 default PDOs (RPDO1 controlword, TPDO1
/// statusword; the others off), heartbeat off, no mode.
pub fn power_up_dictionary(axis: &Axis) -> ObjectDictionary {
    let mut od = ObjectDictionary::new();
    for &(addr, ty, access, mappable, _) in OBJECTS {
        od.insert(addr, access, Value::from_raw(ty, 0), mappable);
    }
    let set = |od: &mut ObjectDictionary, a: Address, v: u32| {
        od.set_raw(a, v).expect("object of the profile");
    };
    set(&mut od, DEVICE_TYPE, DEVICE_TYPE_SERVO);
    set(&mut od, VENDOR_ID, 0x0000_0525);
    set(&mut od, PRODUCT_CODE, 0x0000_0402);
    set(&mut od, cia402::QUICK_STOP_OPTION, 2);
    set(
        &mut od,
        SOFTWARE_LIMIT_MIN,
        axis.to_counts(axis.min_position) as u32,
    );
    set(
        &mut od,
        SOFTWARE_LIMIT_MAX,
        axis.to_counts(axis.max_position) as u32,
    );
    set(
        &mut od,
        cia402::FOLLOWING_ERROR_WINDOW,
        axis.to_counts(axis.following_error_window).unsigned_abs(),
    );
    set(
        &mut od,
        cia402::FOLLOWING_ERROR_TIMEOUT,
        axis.following_error_timeout_ms.into(),
    );
    set(
        &mut od,
        cia402::QUICK_STOP_DECELERATION,
        axis.to_counts(axis.quick_stop_deceleration).unsigned_abs(),
    );
    set(&mut od, cia402::INTERPOLATION_PERIOD, 40);
    set(&mut od, INTERPOLATION_INDEX, (-4i8) as u8 as u32);
    let single =
        |a: Address, ty: DataType| PdoMapping::new(&[MappedObject { addr: a, ty }]).expect("fits");
    let rpdo1 = PdoConfig {
        cob_id: crate::cob::rpdo(1, axis.node),
        transmission_type: 255,
        mapping: single(cia402::CONTROLWORD, DataType::U16),
    };
    let tpdo1 = PdoConfig {
        cob_id: crate::cob::tpdo(1, axis.node),
        transmission_type: 255,
        mapping: single(cia402::STATUSWORD, DataType::U16),
    };
    for n in 1..=4u8 {
        let (r, t) = if n == 1 {
            (Some(&rpdo1), Some(&tpdo1))
        } else {
            (None, None)
        };
        pdo::insert_pdo_entries(
            &mut od,
            Direction::Receive,
            n,
            crate::cob::rpdo(n, axis.node),
            r,
        );
        pdo::insert_pdo_entries(
            &mut od,
            Direction::Transmit,
            n,
            crate::cob::tpdo(n, axis.node),
            t,
        );
    }
    od
}

/// The SDO downloads of the driver's bring-up of one drive, in order: heartbeat, mode CSP,
/// quick stop option, limits, following error, interpolation period, then every PDO of the
/// plan (the other PDOs are switched off).
pub fn bring_up_writes(
    axis: &Axis,
    heartbeat_period_ms: u16,
    quick_stop_option: i16,
    sync_period: std::time::Duration,
    plan: &PdoPlan,
) -> Vec<(Address, Value)> {
    let (ip, ip_index) = interpolation_period(sync_period);
    let mut w = vec![
        (HEARTBEAT_TIME, Value::u16(heartbeat_period_ms)),
        (cia402::MODES_OF_OPERATION, Value::i8(cia402::MODE_CSP)),
        (cia402::QUICK_STOP_OPTION, Value::i16(quick_stop_option)),
        (
            SOFTWARE_LIMIT_MIN,
            Value::i32(axis.to_counts(axis.min_position)),
        ),
        (
            SOFTWARE_LIMIT_MAX,
            Value::i32(axis.to_counts(axis.max_position)),
        ),
        (
            cia402::FOLLOWING_ERROR_WINDOW,
            Value::u32(axis.to_counts(axis.following_error_window).unsigned_abs()),
        ),
        (
            cia402::FOLLOWING_ERROR_TIMEOUT,
            Value::u16(axis.following_error_timeout_ms),
        ),
        (
            cia402::QUICK_STOP_DECELERATION,
            Value::u32(axis.to_counts(axis.quick_stop_deceleration).unsigned_abs()),
        ),
        (INTERPOLATION_INDEX, Value::i8(ip_index)),
        (cia402::INTERPOLATION_PERIOD, Value::u8(ip)),
    ];
    for (direction, list) in [
        (Direction::Receive, &plan.rpdos),
        (Direction::Transmit, &plan.tpdos),
    ] {
        for n in 1..=4u8 {
            match list.iter().find(|p| p.number == n) {
                Some(p) => w.extend(pdo::configuration_writes(
                    direction,
                    n,
                    &p.for_node(axis.node),
                )),
                None => w.push((
                    Address::new(direction.comm_index(n), 1),
                    Value::u32(
                        pdo::COB_INVALID
                            | u32::from(match direction {
                                Direction::Receive => crate::cob::rpdo(n, axis.node),
                                Direction::Transmit => crate::cob::tpdo(n, axis.node),
                            }),
                    ),
                )),
            }
        }
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::AxisUnit;
    use crate::sdo::{AbortCode, SdoHandler};

    fn axis() -> Axis {
        Axis {
            name: "j".into(),
            node: 3,
            unit: AxisUnit::Radian,
            counts_per_unit: 1.0e6,
            min_position: -3.0,
            max_position: 3.0,
            max_velocity: 1.5,
            max_acceleration: 5.0,
            rated_effort: 80.0,
            following_error_window: 0.05,
            following_error_timeout_ms: 20,
            quick_stop_deceleration: 5.0,
            initial_position: 0.0,
        }
    }

    struct Drive(ObjectDictionary);
    impl SdoHandler for Drive {
        fn sdo_read(&mut self, addr: Address) -> Result<Value, AbortCode> {
            self.0.sdo_read(addr)
        }
        fn sdo_write(&mut self, addr: Address, bytes: &[u8]) -> Result<(), AbortCode> {
            pdo::check_parameter_write(&self.0, addr, bytes)?;
            self.0.sdo_write(addr, bytes).map(|_| ())
        }
    }

    #[test]
    fn default_plan_and_bring_up_are_accepted_by_a_drive() {
        let plan = PdoSection::default().validate().unwrap();
        assert_eq!(plan.rpdos.len(), 1);
        assert_eq!(plan.tpdos.len(), 2);
        let a = axis();
        let mut d = Drive(power_up_dictionary(&a));
        assert!(
            pdo::read_config(&d.0, Direction::Transmit, 1).is_some(),
            "CiA 402 default"
        );
        let writes = bring_up_writes(&a, 50, 6, std::time::Duration::from_millis(4), &plan);
        for (addr, v) in &writes {
            let (b, n) = v.to_le_bytes();
            d.sdo_write(*addr, &b[..n])
                .unwrap_or_else(|e| panic!("{addr}: {e}"));
        }
        let t1 = pdo::read_config(&d.0, Direction::Transmit, 1).unwrap();
        assert_eq!(t1, plan.tpdos[0].for_node(3));
        assert_eq!(t1.cob_id, 0x183);
        assert_eq!(
            pdo::read_config(&d.0, Direction::Transmit, 2)
                .unwrap()
                .cob_id,
            0x283
        );
        assert_eq!(
            pdo::read_config(&d.0, Direction::Receive, 1)
                .unwrap()
                .cob_id,
            0x203
        );
        assert!(pdo::read_config(&d.0, Direction::Transmit, 3).is_none());
        assert_eq!(d.0.get_i64(cia402::MODES_OF_OPERATION), 8);
        assert_eq!(d.0.get_raw(cia402::INTERPOLATION_PERIOD), 40);
        assert_eq!(d.0.get_i64(SOFTWARE_LIMIT_MIN), -3_000_000);
    }

    #[test]
    fn plan_errors_name_the_key() {
        let mut s = PdoSection::default();
        s.rpdo[0].objects = vec!["6040:00".into()];
        assert_eq!(s.validate().unwrap_err().key, "pdo.rpdo");
        let mut s = PdoSection::default();
        s.tpdo[1].objects.push("1017:00".into());
        assert_eq!(s.validate().unwrap_err().key, "pdo.tpdo[1].objects");
        let mut s = PdoSection::default();
        s.tpdo[1].objects = vec!["6064:00".into(), "606C:00".into(), "6077:00".into()];
        assert!(s.validate().unwrap_err().message.contains("64 bits"));
        let mut s = PdoSection::default();
        s.tpdo[1].cob_id_base = 0x180;
        assert_eq!(s.validate().unwrap_err().key, "pdo.tpdo[1].cob_id_base");
        assert_eq!(parse_address("0x607A:0"), Some(cia402::TARGET_POSITION));
        assert_eq!(parse_address("607A"), None);
    }
}
