//! Fixed-capacity UTF-8 strings for shared memory.
use iceoryx2::prelude::ZeroCopySend;

/// Text longer than a fixed-capacity field allows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FixedStringError {
    /// Capacity of the field in bytes.
    pub capacity: usize,
    /// Length of the rejected text in bytes.
    pub len: usize,
}

impl core::fmt::Display for FixedStringError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "text of {} bytes does not fit a field of {} bytes",
            self.len, self.capacity
        )
    }
}

impl std::error::Error for FixedStringError {}

macro_rules! fixed_string {
    ($(#[$doc:meta])* $name:ident, $cap:expr, $type_name:literal) => {
        $(#[$doc])*
        ///
        /// UTF-8, NUL-padded; the text ends at the first NUL byte or at the capacity.
        #[repr(C)]
        #[derive(
            Clone, Copy, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable,
            ZeroCopySend,
        )]
        #[type_name($type_name)]
        pub struct $name {
            /// The UTF-8 bytes, NUL-padded.
            pub bytes: [u8; $cap],
        }

        impl $name {
            /// Capacity in bytes.
            pub const CAPACITY: usize = $cap;

            /// Builds the field from `text`, failing when it does not fit.
            pub fn new(text: &str) -> Result<Self, FixedStringError> {
                let src = text.as_bytes();
                if src.len() > $cap {
                    return Err(FixedStringError { capacity: $cap, len: src.len() });
                }
                let mut bytes = [0u8; $cap];
                bytes[..src.len()].copy_from_slice(src);
                Ok(Self { bytes })
            }

            /// Builds the field from `text`, cutting it at a character boundary to fit.
            pub fn truncating(text: &str) -> Self {
                let mut end = text.len().min($cap);
                while !text.is_char_boundary(end) {
                    end -= 1;
                }
                Self::new(&text[..end]).expect("cut to capacity")
            }

            /// The text; invalid UTF-8 (from a foreign writer) is cut at the first bad byte.
            pub fn as_str(&self) -> &str {
                let len = self.bytes.iter().position(|&b| b == 0).unwrap_or($cap);
                match core::str::from_utf8(&self.bytes[..len]) {
                    Ok(s) => s,
                    Err(e) => core::str::from_utf8(&self.bytes[..e.valid_up_to()])
                        .expect("valid prefix"),
                }
            }
        }

        impl Default for $name {
            fn default() -> Self {
                Self { bytes: [0; $cap] }
            }
        }

        impl core::fmt::Debug for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                core::fmt::Debug::fmt(self.as_str(), f)
            }
        }

        impl core::fmt::Display for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str(self.as_str())
            }
        }
    };
}

fixed_string!(
    /// A coordinate frame name, e.g. `camera_optical`, `world`, `base_link`.
    FrameId, 32, "rescue_grasp/FrameId/v1"
);
fixed_string!(
    /// A short name: a process, a joint.
    Name, 32, "rescue_grasp/Name/v1"
);
fixed_string!(
    /// A human-readable status line.
    Text, 128, "rescue_grasp/Text/v1"
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_limits() {
        assert_eq!(FrameId::new("world").unwrap().as_str(), "world");
        assert_eq!(FrameId::new(&"x".repeat(32)).unwrap().as_str().len(), 32);
        let err = FrameId::new(&"x".repeat(33)).unwrap_err();
        assert_eq!(
            err,
            FixedStringError {
                capacity: 32,
                len: 33
            }
        );
        // 'é' is two bytes: cutting must not split it.
        let t = Name::truncating(&format!("{}é", "a".repeat(31)));
        assert_eq!(t.as_str(), "a".repeat(31));
    }

    #[test]
    fn foreign_invalid_utf8_is_cut() {
        let mut n = Name::default();
        n.bytes[..4].copy_from_slice(&[b'a', b'b', 0xff, b'c']);
        assert_eq!(n.as_str(), "ab");
    }
}
