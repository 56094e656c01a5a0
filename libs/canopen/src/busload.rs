//! Bus load of classical CAN frames (ISO 11898-1, standard identifiers).
//!
//! A data frame with `n` bytes has `47 + 8n` bits (SOF, 11-bit id, RTR, IDE, r0, DLC,
//! data, CRC, delimiters, ACK, EOF, intermission) of which `34 + 8n` are subject to bit
//! stuffing, adding at most `floor((34 + 8n - 1) / 4)` stuff bits.

use std::time::Duration;

/// Worst-case bits on the wire of a standard-id data frame with `data_len` bytes.
pub fn frame_bits_worst_case(data_len: usize) -> u32 {
    let n = data_len.min(8) as u32;
    47 + 8 * n + (34 + 8 * n - 1) / 4
}

/// Fraction of the bus a periodic set of frames uses: `frames_bits` per `period` at
/// `bitrate_bps`; `None` for an unlimited bus (bit rate 0).
pub fn load(frames_bits: u32, period: Duration, bitrate_bps: u32) -> Option<f64> {
    (bitrate_bps > 0)
        .then(|| f64::from(frames_bits) / (period.as_secs_f64() * f64::from(bitrate_bps)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_frame_sizes() {
        assert_eq!(frame_bits_worst_case(0), 55);
        assert_eq!(frame_bits_worst_case(8), 135);
        assert_eq!(frame_bits_worst_case(6), 47 + 48 + 20);
        // 100 frames of 8 bytes per ms at 1 Mbit/s: 13.5 times the bus.
        let l = load(100 * 135, Duration::from_millis(1), 1_000_000).unwrap();
        assert!((l - 13.5).abs() < 1e-9);
        assert_eq!(load(1000, Duration::from_millis(1), 0), None);
    }
}
