//! CANopen frame decoding as the arm driver and the drive simulator see the bus: every frame
//! of the input goes through COB-ID classification, NMT command and heartbeat decoding, the
//! NMT slave and heartbeat consumer state machines, SYNC and EMCY decoding, the SDO server
//! (on a drive's power-up object dictionary) and client, the PDO plan of the project's
//! network (decode and unpack), the CiA 402 statusword/controlword decoders and error frames.
//!
//! Input: 13 bytes per frame (raw id u32 LE with flag bits, length byte, 8 data bytes).
#![no_main]

use std::sync::OnceLock;
use std::time::{Duration, Instant};

use canopen::config::{Network, NetworkConfig};
use canopen::nmt::{self, HeartbeatConsumer, NmtSlave};
use canopen::sdo::{SdoClient, SdoServer};
use canopen::{CanFrame, CobKind, ErrorFrame, NodeId};
use libfuzzer_sys::fuzz_target;

fn network() -> &'static Network {
    static NET: OnceLock<Network> = OnceLock::new();
    NET.get_or_init(|| {
        let text = include_str!("../../config/canopen.toml");
        let config: NetworkConfig =
            transport::config::parse_toml(text, std::path::Path::new("config/canopen.toml"))
                .expect("config/canopen.toml parses");
        config.validate(8).expect("config/canopen.toml is valid")
    })
}

fuzz_target!(|data: &[u8]| {
    let net = network();
    let axis = &net.axes[0];
    let node: NodeId = axis.node;
    let mut od = canopen::profile::power_up_dictionary(axis);
    let server = SdoServer::new(node);
    let mut client = SdoClient::new(node, Duration::from_millis(50));
    let mut slave = NmtSlave::new(node);
    let mut consumer = HeartbeatConsumer::new();
    let t0 = Instant::now();
    consumer.watch(node, Duration::from_millis(100));
    let mut drive = canopen::cia402::Drive::new();

    for (i, chunk) in data.chunks_exact(13).enumerate() {
        let id = u32::from_le_bytes(chunk[0..4].try_into().expect("4 bytes"));
        let mut raw = [0u8; 8];
        raw.copy_from_slice(&chunk[5..13]);
        // The length byte as a corrupt bus could deliver it (0..=255), not only 0..=8.
        let frame = CanFrame {
            id,
            data: raw,
            len: chunk[4],
        };
        let now = t0 + Duration::from_millis(i as u64);
        let _ = frame.to_string();
        let _ = frame.payload();
        let _ = CobKind::of_frame(&frame);
        let _ = nmt::decode_command(&frame);
        let _ = nmt::decode_heartbeat(&frame);
        let _ = slave.on_frame(&frame);
        let _ = consumer.on_frame(&frame, now);
        let _ = consumer.check(now);
        let _ = canopen::sync::decode(&frame);
        let _ = canopen::emcy::Emcy::from_frame(&frame);
        let _ = server.on_frame(&frame, &mut od);
        if !client.is_busy() {
            let addr = canopen::od::Address::new(u16::from_le_bytes([raw[1], raw[2]]), raw[3]);
            let _ = if raw[0] & 1 == 0 {
                client.upload(addr, now)
            } else {
                client.download(addr, canopen::od::Value::u32(u32::from(raw[4])), now)
            };
        }
        let _ = client.on_frame(&frame);
        let _ = client.check_timeout(now);
        let payload = &raw[..usize::from(frame.len.min(8))];
        for pdo in net.plan.rpdos.iter().chain(&net.plan.tpdos) {
            let _ = pdo.mapping.decode(payload);
            let _ = pdo.mapping.unpack(payload, &mut od);
        }
        let word = u16::from_le_bytes([raw[0], raw[1]]);
        let prev = u16::from_le_bytes([raw[2], raw[3]]);
        let _ = canopen::cia402::State::from_statusword(word);
        let _ = canopen::cia402::Command::decode(word, prev);
        let _ = drive.on_controlword(
            word,
            canopen::cia402::QuickStopOption::from_code(i64::from(raw[4] as i8)),
        );
        let _ = drive.statusword(prev);
        let err = ErrorFrame::from_raw(id, raw);
        let _ = err.controller_state();
        let _ = err.error_counters();
        let _ = err.is_bus_off();
        let _ = err.is_recovery();
        let _ = err.to_string();
    }
});
