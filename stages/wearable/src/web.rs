//! The web wearable's HTTP side (`tandem-hmi --web PORT`), on 127.0.0.1
//! only. The page (`page/`, compiled in) asks for the map once and then
//! follows the wearable's view by server-sent events; a tap on a button
//! posts the choice. The iceoryx2 ports stay on the process's main thread
//! (`ports::Wearable`): this side gets each new view on a `watch` channel
//! and hands each posted choice over as a `Job`, whose answer it returns.
//!
//! | route | what |
//! |---|---|
//! | `GET /` | the page (`wearable.js`, `wearable.css` beside it) |
//! | `GET /map` | the run's map (`tandem_map::Map` as JSON) |
//! | `GET /state` | the view now (`WearableState::view_json`) |
//! | `GET /events` | the view on every change, as `view` events |
//! | `POST /choice` | `{"alert_id", "choice", "goal"?}`: 200 with the answer, or a 4xx `{"error", "message"}` |

use crate::state::{Answer, ChoiceError, ChoiceRequest};
use axum::body::Bytes;
use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use futures_util::Stream;
use std::convert::Infallible;
use std::net::{Ipv4Addr, SocketAddr};
use std::sync::{mpsc, Arc};
use tokio::sync::{oneshot, watch};

const INDEX: &str = include_str!("../page/index.html");
const SCRIPT: &str = include_str!("../page/wearable.js");
const STYLE: &str = include_str!("../page/wearable.css");

/// A choice the page posted, for the thread that owns the ports.
pub struct Job {
    pub request: ChoiceRequest,
    pub reply: oneshot::Sender<Result<Answer, ChoiceError>>,
}

/// The running server, as the ports' thread sees it.
pub struct Server {
    /// Where it listens (127.0.0.1 and the port asked for, or the free
    /// one given for port 0).
    pub addr: SocketAddr,
    /// Send the newest view here (`WearableState::view_json`).
    pub view: watch::Sender<Arc<str>>,
    /// The posted choices to check and send.
    pub jobs: mpsc::Receiver<Job>,
}

#[derive(Clone)]
struct App {
    map: Arc<str>,
    view: watch::Receiver<Arc<str>>,
    jobs: mpsc::Sender<Job>,
}

/// Binds 127.0.0.1:`port` and serves on a thread of its own; `map_json`
/// is the run's map, `view` the first view.
pub fn start(port: u16, map_json: String, view: String) -> std::io::Result<Server> {
    let listener = std::net::TcpListener::bind((Ipv4Addr::LOCALHOST, port))?;
    listener.set_nonblocking(true)?;
    let addr = listener.local_addr()?;
    let (view_tx, view_rx) = watch::channel(Arc::<str>::from(view));
    let (jobs_tx, jobs_rx) = mpsc::channel();
    let app = App {
        map: map_json.into(),
        view: view_rx,
        jobs: jobs_tx,
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .enable_time()
        .build()?;
    std::thread::Builder::new()
        .name("web".into())
        .spawn(move || {
            let served = rt.block_on(async move {
                let listener = tokio::net::TcpListener::from_std(listener)?;
                axum::serve(listener, router(app)).await
            });
            if let Err(e) = served {
                tracing::error!("web wearable on {addr}: {e}");
                std::process::exit(1);
            }
        })?;
    Ok(Server {
        addr,
        view: view_tx,
        jobs: jobs_rx,
    })
}

fn router(app: App) -> Router {
    Router::new()
        .route(
            "/",
            get(|| async { page("text/html; charset=utf-8", INDEX) }),
        )
        .route(
            "/wearable.js",
            get(|| async { page("text/javascript; charset=utf-8", SCRIPT) }),
        )
        .route(
            "/wearable.css",
            get(|| async { page("text/css; charset=utf-8", STYLE) }),
        )
        .route(
            "/map",
            get(|State(a): State<App>| async move { json(&a.map) }),
        )
        .route(
            "/state",
            get(|State(a): State<App>| async move { json(&a.view.borrow()) }),
        )
        .route("/events", get(events))
        .route("/choice", post(choice))
        .with_state(app)
}

fn page(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-store"),
        ],
        body,
    )
        .into_response()
}

fn json(body: &str) -> Response {
    reply(StatusCode::OK, body.to_string())
}

fn reply(status: StatusCode, body: String) -> Response {
    (
        status,
        [
            (header::CONTENT_TYPE, "application/json"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        body,
    )
        .into_response()
}

/// The view now, then on every change. A slow tab only misses
/// intermediate views (a `watch` keeps the newest).
async fn events(State(a): State<App>) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let stream = futures_util::stream::unfold((a.view, true), |(mut rx, first)| async move {
        if !first && rx.changed().await.is_err() {
            return None;
        }
        let data = rx.borrow_and_update().clone();
        let event = Event::default().event("view").data(&*data);
        Some((Ok(event), (rx, false)))
    });
    Sse::new(stream).keep_alive(KeepAlive::default())
}

async fn choice(State(a): State<App>, body: Bytes) -> Response {
    let request = match parse(&body) {
        Ok(r) => r,
        Err(e) => return refused(&e),
    };
    let (tx, rx) = oneshot::channel();
    let gone = || refused(&ChoiceError::NotSent("the wearable is stopping".into()));
    if a.jobs.send(Job { request, reply: tx }).is_err() {
        return gone();
    }
    match rx.await {
        Ok(Ok(answer)) => {
            let body = serde_json::json!({
                "alert_id": answer.alert_id,
                "choice": answer.choice.kind().name(),
                "message": answer.text(),
            });
            reply(StatusCode::OK, body.to_string())
        }
        Ok(Err(e)) => refused(&e),
        Err(_) => gone(),
    }
}

/// A choice is a JSON object (serde would take `[1, "wait"]` too).
fn parse(body: &[u8]) -> Result<ChoiceRequest, ChoiceError> {
    let malformed = |e: serde_json::Error| ChoiceError::Malformed(e.to_string());
    let value: serde_json::Value = serde_json::from_slice(body).map_err(malformed)?;
    if !value.is_object() {
        return Err(ChoiceError::Malformed("a choice is a JSON object".into()));
    }
    serde_json::from_value(value).map_err(malformed)
}

fn refused(e: &ChoiceError) -> Response {
    let status = StatusCode::from_u16(e.status()).unwrap_or(StatusCode::BAD_REQUEST);
    let body = serde_json::json!({ "error": e.code(), "message": e.to_string() });
    reply(status, body.to_string())
}
