//! The request-response services of [`crate::protocol`] on iceoryx2: the server ports the
//! fusion process answers on, and the client used by other processes, the CLI and the tests.
//!
//! This is the only library module that talks to iceoryx2 (through `transport`'s node and
//! service flavour); the algorithms never see it.

use std::time::{Duration, Instant};

use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, request_response};
use transport::{IoxService, PipelineConfig};

use crate::mesh::Mesh;
use crate::protocol::{MapResponseHeader, MeshRequest, MeshTriangle, PointsRequest, SurfacePoint};

/// Service name (below the pipeline's prefix) of the points service.
pub const POINTS_SERVICE: &str = "fusion/points";
/// Service name (below the pipeline's prefix) of the mesh service.
pub const MESH_SERVICE: &str = "fusion/mesh";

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
    #[error("service {service}: no response within {timeout:?} (is the fusion process running?)")]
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

/// The full iceoryx2 service name of `service` in `pipeline`.
pub fn service_name(pipeline: &PipelineConfig, service: &str) -> String {
    format!("{}/{}", pipeline.pipeline.service_prefix, service)
}

type Factory<Req, Resp> =
    request_response::PortFactory<IoxService, Req, (), [Resp], MapResponseHeader>;

/// The two services of one kind of request: request-response plus its wake-up events.
struct Services<
    Req: core::fmt::Debug + ZeroCopySend + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + 'static,
> {
    name: String,
    rr: Factory<Req, Resp>,
    event: event::PortFactory<IoxService>,
}

impl<Req, Resp> Services<Req, Resp>
where
    Req: core::fmt::Debug + ZeroCopySend + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + 'static,
{
    fn open(node: &Node<IoxService>, name: String) -> Result<Self, ServiceError> {
        let sn: ServiceName = name
            .as_str()
            .try_into()
            .map_err(|e| port_err(&name, "invalid service name", e))?;
        let rr = node
            .service_builder(&sn)
            .request_response::<Req, [Resp]>()
            .response_user_header::<MapResponseHeader>()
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
> {
    name: String,
    server: Server<IoxService, Req, (), [Resp], MapResponseHeader>,
    listener: Listener<IoxService>,
}

impl<Req, Resp> core::fmt::Debug for ServicePort<Req, Resp>
where
    Req: core::fmt::Debug + ZeroCopySend + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + 'static,
{
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ServicePort")
            .field("name", &self.name)
            .finish()
    }
}

impl<Req, Resp> transport::Input for ServicePort<Req, Resp>
where
    Req: core::fmt::Debug + ZeroCopySend + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + 'static,
{
    fn listener(&self) -> &Listener<IoxService> {
        &self.listener
    }
    fn topic(&self) -> &str {
        &self.name
    }
}

impl<Req, Resp> ServicePort<Req, Resp>
where
    Req: core::fmt::Debug + ZeroCopySend + Copy + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + Copy + 'static,
{
    fn create(
        node: &Node<IoxService>,
        name: String,
        initial_len: usize,
    ) -> Result<Self, ServiceError> {
        let s = Services::<Req, Resp>::open(node, name)?;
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
        mut answer: impl FnMut(&Req, &mut Vec<Resp>) -> MapResponseHeader,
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

/// The points service's server port.
pub type PointsPort = ServicePort<PointsRequest, SurfacePoint>;
/// The mesh service's server port.
pub type MeshPort = ServicePort<MeshRequest, MeshTriangle>;

/// Creates the server ports of both services.
pub fn create_servers(
    node: &Node<IoxService>,
    pipeline: &PipelineConfig,
    initial_points: usize,
    initial_triangles: usize,
) -> Result<(PointsPort, MeshPort), ServiceError> {
    Ok((
        PointsPort::create(node, service_name(pipeline, POINTS_SERVICE), initial_points)?,
        MeshPort::create(
            node,
            service_name(pipeline, MESH_SERVICE),
            initial_triangles,
        )?,
    ))
}

struct ClientPort<
    Req: core::fmt::Debug + ZeroCopySend + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + 'static,
> {
    name: String,
    client: Client<IoxService, Req, (), [Resp], MapResponseHeader>,
    notifier: Notifier<IoxService>,
}

impl<Req, Resp> ClientPort<Req, Resp>
where
    Req: core::fmt::Debug + ZeroCopySend + Copy + 'static,
    Resp: core::fmt::Debug + ZeroCopySend + Copy + 'static,
{
    fn create(node: &Node<IoxService>, name: String) -> Result<Self, ServiceError> {
        let s = Services::<Req, Resp>::open(node, name)?;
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

    fn call(
        &self,
        req: Req,
        timeout: Duration,
        out: &mut Vec<Resp>,
    ) -> Result<MapResponseHeader, ServiceError> {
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

/// A client of both services.
pub struct MapClient {
    points: ClientPort<PointsRequest, SurfacePoint>,
    mesh: ClientPort<MeshRequest, MeshTriangle>,
}

impl core::fmt::Debug for MapClient {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("MapClient")
            .field("points", &self.points.name)
            .field("mesh", &self.mesh.name)
            .finish()
    }
}

impl MapClient {
    /// A client on `node` for the services of `pipeline`.
    pub fn new(node: &Node<IoxService>, pipeline: &PipelineConfig) -> Result<Self, ServiceError> {
        Ok(Self {
            points: ClientPort::create(node, service_name(pipeline, POINTS_SERVICE))?,
            mesh: ClientPort::create(node, service_name(pipeline, MESH_SERVICE))?,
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
}

/// Rebuilds an indexed mesh from a triangle soup (vertices shared by bit-identical position).
pub fn index_mesh(triangles: &[MeshTriangle]) -> Mesh {
    let mut mesh = Mesh::default();
    let mut ids: std::collections::HashMap<[u32; 3], u32> =
        std::collections::HashMap::with_capacity(triangles.len());
    for t in triangles {
        let mut tri = [0u32; 3];
        for k in 0..3 {
            let p = t.positions_m[k];
            let key = p.map(f32::to_bits);
            let next = mesh.positions.len() as u32;
            let id = *ids.entry(key).or_insert(next);
            if id == next {
                mesh.positions.push(p);
                mesh.normals.push(t.normals[k]);
                mesh.labels.push(t.label);
            }
            tri[k] = id;
        }
        mesh.triangles.push(tri);
    }
    mesh
}

/// The triangle soup of `mesh` (what the mesh service sends).
pub fn soup(mesh: &Mesh, out: &mut Vec<MeshTriangle>) {
    out.clear();
    out.extend(mesh.triangles.iter().map(|t| MeshTriangle {
        positions_m: t.map(|i| mesh.positions[i as usize]),
        normals: t.map(|i| mesh.normals[i as usize]),
        label: mesh.labels[t[0] as usize],
        reserved: 0,
    }));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn soup_round_trips_to_the_indexed_mesh() {
        let mesh = Mesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [1.0, 1.0, 0.0],
            ],
            normals: vec![[0.0, 0.0, 1.0]; 4],
            labels: vec![7; 4],
            triangles: vec![[0, 1, 2], [1, 3, 2]],
        };
        let mut s = Vec::new();
        soup(&mesh, &mut s);
        assert_eq!(s.len(), 2);
        assert_eq!(index_mesh(&s), mesh);
    }
}
