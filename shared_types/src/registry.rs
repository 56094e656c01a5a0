//! Dispatch from a type name (as in the pipeline config) to the Rust type, so that tools such
//! as the recorder handle every topic of a config without code per topic.

use crate::layout::Describe;
use crate::*;

/// Something done with a message type chosen at run time.
pub trait MessageVisitor {
    /// The result.
    type Output;
    /// Called with the type whose name was asked for.
    fn visit<T: Message + Describe>(self) -> Self::Output;
}

macro_rules! registry {
    ($($t:ty),* $(,)?) => {
        /// Type names of all message types.
        pub const MESSAGE_TYPE_NAMES: &[&str] = &[$(<$t as Message>::TYPE_NAME),*];

        /// Calls `visitor` with the message type named `type_name`; `None` for an unknown name.
        pub fn visit_message_type<V: MessageVisitor>(type_name: &str, visitor: V) -> Option<V::Output> {
            $(if type_name == <$t as Message>::TYPE_NAME {
                return Some(visitor.visit::<$t>());
            })*
            None
        }
    };
}

registry!(
    DepthFrame,
    LabelFrame,
    VoxelBlockBatch,
    SegmentTable,
    GraspCandidates,
    JointState,
    JointTrajectory,
    OperatorCommand,
    ProcedureState,
    ProcessHealth,
    ProbeSample,
    CanFrameLog,
);
