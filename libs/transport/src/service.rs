//! Request-response services on iceoryx2: a server port the event loop waits on, and a
//! blocking client, generic over the request, the response item (responses are dynamic
//! slices sized to the answer) and the response's user header (status and metadata).
//!
//! Every service is two iceoryx2 services of the same name, like a topic: request-response
//! (data) and an event service (the client notifies after sending, waking the server's
//! `run` loop). [`MapClient`] is the client of fusion's map services.

use std::time::{Duration, Instant};

use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, request_response};
use shared_types::VoxelBlock;
use shared_types::map_service::{
    BLOCKS_SERVICE, BlocksRequest, MESH_SERVICE, MapResponseHeader, MeshRequest, MeshTriangle,
    POINTS_SERVICE, PointsRequest, SurfacePoint,
};

use crate::{IoxService, PipelineConfig};

/// What a response's user header must be.
pub trait ResponseHeader: core::fmt::Debug + ZeroCopySend + Copy + Default + 'static {}
impl<T: core::fmt::Debug + ZeroCopySend + Copy + Default + 'static> ResponseHeader for T {}

/// A service operation that failed.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// A service or port could not be created, or an operation on it failed.
    #[error("service {service}: {what}: {message}")]
    Port {
        /// The full service name.
        service: String,
        /// What was done.
        what: &'static str,
        /// iceoryx2's error.
        message: String,
    },
    /// No response came in time.
    #[error("service {service}: no response within {timeout:?} (is its server process running?)")]
    Timeout {
        /// The full service name.
        service: String,
        /// How long was waited.
        timeout: Duration,
    },
    /// The server went away before answering.
    #[error("service {service}: the server disconnected before answering")]
    Disconnected {
        /// The full service name.
        service: String,
    },
}

fn port_err(service: &str, what: &'static str, e: impl core::fmt::Debug) -> ServiceError {
    ServiceError::Port {
        service: service.to_string(),
        what,
        message: format!("{e:?}"),
    }
}

/// The full iceoryx2 service name of `service` (e.g. [`POINTS_SERVICE`]) in `pipeline`.
pub fn service_name(pipeline: &PipelineConfig, service: &str) -> String {
    format!("{}/{}", pipeline.pipeline.service_prefix, service)
}

type Factory<Req, Resp, H> = request_response::PortFactory<IoxService, Req, (), [Resp], H>;

/// The two services of one kind of request: request-response plus its wake-up events.
struct Services<
    Req: core::fmt::Debug + ZeroCopySend + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + 'static,
    H: ResponseHeader,
> {
    name: String,
    rr: Factory<Req, Resp, H>,
    event: event::PortFactory<IoxService>,
}

impl<Req, Resp, H> Services<Req, Resp, H>
where
    Req: core::fmt::Debug + ZeroCopySend + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + 'static,
    H: ResponseHeader,
{
    fn open(node: &Node<IoxService>, name: String) -> Result<Self, ServiceError> {
        let sn: ServiceName = name
            .as_str()
            .try_into()
            .map_err(|e| port_err(&name, "invalid service name", e))?;
        let rr = node
            .service_builder(&sn)
            .request_response::<Req, [Resp]>()
            .response_user_header::<H>()
            .max_servers(2)
            .max_clients(8)
            .max_active_requests_per_client(2)
            .max_response_buffer_size(2)
            .max_nodes(16)
            .open_or_create()
            .map_err(|e| port_err(&name, "open or create the request-response service", e))?;
        let event = node
            .service_builder(&sn)
            .event()
            .max_notifiers(8)
            .max_listeners(2)
            .max_nodes(16)
            .open_or_create()
            .map_err(|e| port_err(&name, "open or create the wake-up event service", e))?;
        Ok(Self { name, rr, event })
    }
}

/// The server side of one service: requests plus a listener the event loop waits on.
pub struct ServicePort<
    Req: core::fmt::Debug + ZeroCopySend + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + 'static,
    H: ResponseHeader,
> {
    name: String,
    server: Server<IoxService, Req, (), [Resp], H>,
    listener: Listener<IoxService>,
}

impl<Req, Resp, H> core::fmt::Debug for ServicePort<Req, Resp, H>
where
    Req: core::fmt::Debug + ZeroCopySend + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + 'static,
    H: ResponseHeader,
{
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ServicePort")
            .field("name", &self.name)
            .finish()
    }
}

impl<Req, Resp, H> crate::Input for ServicePort<Req, Resp, H>
where
    Req: core::fmt::Debug + ZeroCopySend + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + 'static,
    H: ResponseHeader,
{
    fn listener(&self) -> &Listener<IoxService> {
        &self.listener
    }
    fn topic(&self) -> &str {
        &self.name
    }
}

impl<Req, Resp, H> ServicePort<Req, Resp, H>
where
    Req: core::fmt::Debug + ZeroCopySend + Copy + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + Copy + 'static,
    H: ResponseHeader,
{
    /// Opens (or creates) the service `name` and a server whose response slices start at
    /// `initial_len` items and grow in powers of two.
    pub fn create(
        node: &Node<IoxService>,
        name: String,
        initial_len: usize,
    ) -> Result<Self, ServiceError> {
        let s = Services::<Req, Resp, H>::open(node, name)?;
        let server =
            s.rr.server_builder()
                .initial_max_slice_len(initial_len.max(1))
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .create()
                .map_err(|e| port_err(&s.name, "create the server", e))?;
        let listener = s
            .event
            .listener_builder()
            .create()
            .map_err(|e| port_err(&s.name, "create the listener", e))?;
        Ok(Self {
            name: s.name,
            server,
            listener,
        })
    }

    /// The full service name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Answers every pending request: `answer(request, items)` fills `items` (cleared before)
    /// and returns the header; the items are written straight into the loaned response.
    /// Returns how many requests were answered.
    pub fn serve(
        &self,
        items: &mut Vec<Resp>,
        mut answer: impl FnMut(&Req, &mut Vec<Resp>) -> H,
    ) -> Result<usize, ServiceError> {
        let mut n = 0;
        while let Some(active) = self
            .server
            .receive()
            .map_err(|e| port_err(&self.name, "receive a request", e))?
        {
            let req = *active.payload();
            items.clear();
            let header = answer(&req, items);
            let response = active
                .loan_slice_uninit(items.len())
                .map_err(|e| port_err(&self.name, "loan a response", e))?;
            let mut response = response.write_from_slice(items);
            *response.user_header_mut() = header;
            response
                .send()
                .map_err(|e| port_err(&self.name, "send the response", e))?;
            n += 1;
        }
        Ok(n)
    }
}

/// The client side of one service.
pub struct ServiceClient<
    Req: core::fmt::Debug + ZeroCopySend + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + 'static,
    H: ResponseHeader,
> {
    name: String,
    client: Client<IoxService, Req, (), [Resp], H>,
    notifier: Notifier<IoxService>,
}

impl<Req, Resp, H> core::fmt::Debug for ServiceClient<Req, Resp, H>
where
    Req: core::fmt::Debug + ZeroCopySend + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + 'static,
    H: ResponseHeader,
{
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ServiceClient")
            .field("name", &self.name)
            .finish()
    }
}

impl<Req, Resp, H> ServiceClient<Req, Resp, H>
where
    Req: core::fmt::Debug + ZeroCopySend + Copy + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + Copy + 'static,
    H: ResponseHeader,
{
    /// Opens (or creates) the service `name` and a client with a notifier on it.
    pub fn create(node: &Node<IoxService>, name: String) -> Result<Self, ServiceError> {
        let s = Services::<Req, Resp, H>::open(node, name)?;
        let client =
            s.rr.client_builder()
                .create()
                .map_err(|e| port_err(&s.name, "create the client", e))?;
        let notifier = s
            .event
            .notifier_builder()
            .create()
            .map_err(|e| port_err(&s.name, "create the notifier", e))?;
        Ok(Self {
            name: s.name,
            client,
            notifier,
        })
    }

    /// The full service name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Sends `req`, wakes the server and waits up to `timeout` for the answer; fills `out`
    /// with the response's items and returns its header. Retries while no server is connected.
    pub fn call(
        &self,
        req: Req,
        timeout: Duration,
        out: &mut Vec<Resp>,
    ) -> Result<H, ServiceError> {
        let deadline = Instant::now() + timeout;
        // The server may not be there yet (just started): retry until it is.
        let pending = loop {
            let pending = self
                .client
                .loan_uninit()
                .map_err(|e| port_err(&self.name, "loan a request", e))?
                .write_payload(req)
                .send()
                .map_err(|e| port_err(&self.name, "send the request", e))?;
            if pending.number_of_server_connections() > 0 {
                break pending;
            }
            drop(pending);
            if Instant::now() >= deadline {
                return Err(ServiceError::Timeout {
                    service: self.name.clone(),
                    timeout,
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        self.notifier
            .notify()
            .map_err(|e| port_err(&self.name, "notify the server", e))?;
        loop {
            if let Some(r) = pending
                .receive()
                .map_err(|e| port_err(&self.name, "receive the response", e))?
            {
                out.clear();
                out.extend_from_slice(r.payload());
                return Ok(*r.user_header());
            }
            if !pending.is_connected() {
                return Err(ServiceError::Disconnected {
                    service: self.name.clone(),
                });
            }
            if Instant::now() >= deadline {
                return Err(ServiceError::Timeout {
                    service: self.name.clone(),
                    timeout,
                });
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }
}

/// A client of both map services ([`shared_types::map_service`]), answered by fusion.
pub struct MapClient {
    points: ServiceClient<PointsRequest, SurfacePoint, MapResponseHeader>,
    mesh: ServiceClient<MeshRequest, MeshTriangle, MapResponseHeader>,
    blocks: ServiceClient<BlocksRequest, VoxelBlock, MapResponseHeader>,
}

impl core::fmt::Debug for MapClient {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("MapClient")
            .field("points", &self.points.name())
            .field("mesh", &self.mesh.name())
            .field("blocks", &self.blocks.name())
            .finish()
    }
}

impl MapClient {
    /// A client on `node` for the services of `pipeline`.
    pub fn new(node: &Node<IoxService>, pipeline: &PipelineConfig) -> Result<Self, ServiceError> {
        Ok(Self {
            points: ServiceClient::create(node, service_name(pipeline, POINTS_SERVICE))?,
            mesh: ServiceClient::create(node, service_name(pipeline, MESH_SERVICE))?,
            blocks: ServiceClient::create(node, service_name(pipeline, BLOCKS_SERVICE))?,
        })
    }

    /// Asks for surface points; fills `out` (segment points first, then scene points).
    pub fn points(
        &self,
        req: PointsRequest,
        timeout: Duration,
        out: &mut Vec<SurfacePoint>,
    ) -> Result<MapResponseHeader, ServiceError> {
        self.points.call(req, timeout, out)
    }

    /// Asks for a mesh; fills `out` with its triangles.
    pub fn mesh(
        &self,
        req: MeshRequest,
        timeout: Duration,
        out: &mut Vec<MeshTriangle>,
    ) -> Result<MapResponseHeader, ServiceError> {
        self.mesh.call(req, timeout, out)
    }

    /// Asks for one page of the map's blocks; fills `out`.
    pub fn blocks(
        &self,
        req: BlocksRequest,
        timeout: Duration,
        out: &mut Vec<VoxelBlock>,
    ) -> Result<MapResponseHeader, ServiceError> {
        self.blocks.call(req, timeout, out)
    }

    /// Every block of the map, page by page (`page` blocks each, `timeout` per page), each
    /// handed to `apply` with the map's voxel size. Returns the number of blocks. The map
    /// may change while paging: what changes meanwhile also comes on `map_blocks`.
    pub fn all_blocks(
        &self,
        page: u32,
        timeout: Duration,
        mut apply: impl FnMut(f32, &VoxelBlock),
    ) -> Result<usize, ServiceError> {
        let mut out = Vec::new();
        let mut first = 0u32;
        let mut n = 0usize;
        loop {
            let req = BlocksRequest {
                first_block: first,
                max_blocks: page.max(1),
                reserved: [0; 2],
            };
            let h = self.blocks(req, timeout, &mut out)?;
            for b in &out {
                apply(h.voxel_size_m, b);
            }
            n += out.len();
            first += out.len() as u32;
            if out.is_empty() || first >= h.block_count {
                return Ok(n);
            }
        }
    }
}
