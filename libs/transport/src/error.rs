/// A transport operation that failed, with the topic it concerned.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The topic key is not in the pipeline file.
    #[error("topic `{topic}` is not defined in the pipeline config (defined: {defined})")]
    UnknownTopic {
        /// The topic key asked for.
        topic: String,
        /// The keys that exist, comma-separated.
        defined: String,
    },
    /// The pipeline file says the topic carries another type than the code uses.
    #[error("topic `{topic}` is configured with type {configured} but the code uses {used}")]
    TypeMismatch {
        /// The topic key.
        topic: String,
        /// Type name in the config.
        configured: String,
        /// Type name of the Rust type.
        used: &'static str,
    },
    /// The iceoryx2 node could not be created.
    #[error("iceoryx2 node: {message}")]
    Node {
        /// What failed.
        message: String,
    },
    /// A service (topic) could not be opened or created.
    #[error("topic `{topic}` (service {service}): {message}")]
    Service {
        /// The topic key.
        topic: String,
        /// The iceoryx2 service name.
        service: String,
        /// What failed.
        message: String,
    },
    /// A port operation (create, loan, send, receive, notify) failed.
    #[error("topic `{topic}`: {operation}: {message}")]
    Port {
        /// The topic key.
        topic: String,
        /// The operation.
        operation: &'static str,
        /// What failed.
        message: String,
    },
    /// The event loop failed.
    #[error("event loop: {message}")]
    WaitSet {
        /// What failed.
        message: String,
    },
    /// The pipeline config could not be loaded.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
}
