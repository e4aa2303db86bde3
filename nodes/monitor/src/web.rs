//! The HTTP side: the page, its live feed (a WebSocket), operator sign-in and commands, and
//! the review of recordings.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::Json;
use axum::extract::ws::{Message as WsMessage, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde::Deserialize;
use serde_json::{Value, json};
use tokio::sync::broadcast::error::RecvError;

use messages::{Command, EventKind, OperatorCommand, Room, SecretKey, Signer, Trust};

use crate::feed::Feed;
use crate::flow::InFlight;
use crate::review::Reviews;

const SESSION_COOKIE: &str = "eyegate_session";
/// A sign-in lasts a shift at most.
pub const SESSION_LENGTH: Duration = Duration::from_secs(8 * 3600);
/// Failed sign-ins of one operator name before the monitor stops trying keys for it...
pub const SIGN_IN_ATTEMPTS: u32 = 5;
/// ...for this long after the first of them.
pub const SIGN_IN_PAUSE: Duration = Duration::from_secs(60);

/// A signed-in operator: their name and a publisher sealing their commands with the key
/// they signed in with (held for the session only; the monitor holds no key of its own
/// for commands).
pub struct OperatorSession {
    pub name: String,
    pub commands: transport::Publisher<OperatorCommand>,
    /// After this the session is over and the operator signs in again.
    pub expires: Instant,
    /// Their key, for a treatment session they start from the page (crate::session).
    pub secret: SecretKey,
}

pub struct App {
    pub room: Room,
    pub node: String,
    pub feed: Arc<Feed>,
    /// Calibration, plan and their ids, for the page's header and geometry view.
    pub files: Value,
    /// The room's trust file: an operator signs in with a key it lists as an operator's.
    pub trust: Option<Arc<Trust>>,
    /// Operators' passwords: with them an operator signs in with a password, not a key.
    pub accounts: Option<Arc<accounts::Accounts>>,
    pub bus: transport::Bus,
    pub events: transport::Publisher<messages::Event>,
    /// Session token -> the operator signed in with it.
    pub sessions: Mutex<HashMap<String, Arc<OperatorSession>>>,
    pub reviews: Reviews,
    /// The page's view of the room (the feed, the recordings) without signing in: on
    /// loopback only; off it, an operator signs in first.
    pub open_view: bool,
    /// Served over HTTPS.
    pub https: bool,
    /// Operator name -> failed sign-ins since the first of them.
    pub failures: Mutex<HashMap<String, (u32, Instant)>>,
    /// The treatment session run from the page.
    pub runs: crate::session::Sessions,
}

pub fn router(app: Arc<App>) -> axum::Router {
    axum::Router::new()
        .route("/", get(page))
        .route("/app.js", get(script))
        .route("/style.css", get(style))
        .route("/favicon.ico", get(|| async { StatusCode::NO_CONTENT }))
        .route("/feed", get(feed))
        .route("/api/login", post(login))
        .route("/api/logout", post(logout))
        .route("/api/command", post(command))
        .route("/api/session", get(session_status))
        .route("/api/session/start", post(session_start))
        .route("/api/session/answer", post(session_answer))
        .route("/api/session/stop", post(session_stop))
        .route("/api/recordings", get(recordings))
        .route("/api/review/open", post(review_open))
        .route("/api/review/status", get(review_status))
        .route("/api/review/at", get(review_at))
        .with_state(app)
}

fn asset(media: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, media),
            (header::CACHE_CONTROL, "no-store"),
        ],
        body,
    )
        .into_response()
}

async fn page() -> Response {
    asset("text/html; charset=utf-8", include_str!("page/index.html"))
}

async fn script() -> Response {
    asset(
        "text/javascript; charset=utf-8",
        include_str!("page/app.js"),
    )
}

async fn style() -> Response {
    asset("text/css; charset=utf-8", include_str!("page/style.css"))
}

/// The operator signed in on this browser, if any.
fn operator_of(app: &App, headers: &HeaderMap) -> Option<String> {
    session_of(app, headers).map(|s| s.name.clone())
}

fn session_of(app: &App, headers: &HeaderMap) -> Option<Arc<OperatorSession>> {
    let token = headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|pair| pair.trim().split_once('='))
        .find(|(name, _)| *name == SESSION_COOKIE)
        .map(|(_, value)| value.to_owned())?;
    let mut sessions = app.sessions.lock().unwrap_or_else(|e| e.into_inner());
    let session = sessions.get(&token).cloned()?;
    if Instant::now() >= session.expires {
        sessions.remove(&token);
        return None;
    }
    Some(session)
}

/// The request comes from this monitor's own page: its `Origin` (a browser sends one with
/// every WebSocket and every POST of a script) names the host it asked for. A page of
/// another site cannot drive a signed-in operator's browser here.
fn same_origin(headers: &HeaderMap, required: bool) -> bool {
    let Some(origin) = headers.get(header::ORIGIN) else {
        return !required;
    };
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok());
    let origin = origin.to_str().ok().and_then(|o| {
        o.strip_prefix("https://")
            .or_else(|| o.strip_prefix("http://"))
    });
    matches!((origin, host), (Some(o), Some(h)) if o == h)
}

fn cross_origin() -> Response {
    refuse(
        StatusCode::FORBIDDEN,
        "not this monitor's own page (its Origin and Host differ)",
    )
}

/// The operator signed in on this monitor's own page: a handler that takes it answers
/// nobody else (a cross-origin request 403, no sign-in 403).
struct SignedIn(Arc<OperatorSession>);

impl axum::extract::FromRequestParts<Arc<App>> for SignedIn {
    type Rejection = Response;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        app: &Arc<App>,
    ) -> Result<Self, Self::Rejection> {
        if !same_origin(&parts.headers, false) {
            return Err(cross_origin());
        }
        session_of(app, &parts.headers)
            .map(SignedIn)
            .ok_or_else(|| refuse(StatusCode::FORBIDDEN, "sign in as an operator first"))
    }
}

/// Off loopback, the room is shown to a signed-in operator only.
fn may_view(app: &App, headers: &HeaderMap) -> bool {
    app.open_view || session_of(app, headers).is_some()
}

async fn feed(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    upgrade: WebSocketUpgrade,
) -> Response {
    if !same_origin(&headers, true) {
        return cross_origin();
    }
    let operator = operator_of(&app, &headers);
    upgrade.on_upgrade(move |socket| stream(app, operator, socket))
}

async fn stream(app: Arc<App>, operator: Option<String>, mut socket: WebSocket) {
    if !app.open_view && operator.is_none() {
        return locked(&app, socket).await;
    }
    // Subscribe before the snapshot, so nothing falls between the two.
    let mut updates = app.feed.subscribe();
    let hello = json!({
        "t": "hello",
        "room": app.room.as_str(),
        "node": app.node,
        "operator": operator,
        "sign_in": app.trust.is_some(),
        "sign_in_with": sign_in_with(&app),
        "files": app.files,
        "snapshot": app.feed.snapshot(),
    });
    let hello = hello.to_string();
    let hello_len = hello.len();
    if socket.send(WsMessage::Text(hello.into())).await.is_err() {
        return;
    }
    let mut flight = InFlight::default();
    flight.sent(hello_len, Instant::now());
    loop {
        tokio::select! {
            update = updates.recv() => match update {
                // A page too slow to keep up loses live updates, never state, and what it
                // shows is never older than it looks (crate::flow).
                Ok(update) if update.stale() || !flight.admits(&update, Instant::now()) => {
                    app.feed.skipped(1)
                }
                Ok(update) => {
                    let text = update.text_now();
                    let bytes = text.len();
                    if socket.send(WsMessage::Text(text.into())).await.is_err() {
                        return;
                    }
                    flight.sent(bytes, Instant::now());
                }
                Err(RecvError::Lagged(n)) => app.feed.skipped(n),
                Err(RecvError::Closed) => return,
            },
            incoming = socket.recv() => match incoming {
                Some(Ok(WsMessage::Close(_))) | Some(Err(_)) | None => return,
                Some(Ok(WsMessage::Text(text))) => {
                    if let Some(n) = crate::flow::ack_of(text.as_str()) {
                        flight.acked(n);
                    }
                }
                Some(Ok(_)) => {}
            },
        }
    }
}

/// The page of a monitor off loopback before signing in: the sign-in form, nothing of the
/// room (its gate shows NO DATA).
async fn locked(app: &App, mut socket: WebSocket) {
    let hello = json!({
        "t": "hello",
        "room": app.room.as_str(),
        "node": app.node,
        "operator": null,
        "sign_in": app.trust.is_some(),
        "sign_in_with": sign_in_with(app),
        "files": {},
        "snapshot": {"health": [], "alive": {}, "cameras": [], "events": []},
    });
    if socket
        .send(WsMessage::Text(hello.to_string().into()))
        .await
        .is_err()
    {
        return;
    }
    while let Some(Ok(message)) = socket.recv().await {
        if matches!(message, WsMessage::Close(_)) {
            return;
        }
    }
}

/// What the sign-in asks for: a password where the room has accounts, else the key.
fn sign_in_with(app: &App) -> &'static str {
    if app.accounts.is_some() {
        "password"
    } else {
        "key"
    }
}

#[derive(Deserialize)]
struct Login {
    operator: String,
    #[serde(default)]
    key: Option<String>,
    #[serde(default)]
    password: Option<String>,
}

fn refuse(status: StatusCode, why: &str) -> Response {
    (status, Json(json!({"ok": false, "error": why}))).into_response()
}

/// Publishes an operator's action as an event; the pages show it as it comes back from the
/// bus, as the recorder keeps it.
fn log_action(app: &App, operator: &str, action: &str) {
    let event = messages::Event::new(
        &app.node,
        nodekit::realtime_ns(),
        EventKind::OperatorAction {
            operator: messages::bounded_text(operator.to_owned()),
            action: action.to_owned(),
        },
        format!("operator {operator}: {action}"),
    );
    if let Err(e) = app.events.put(&event) {
        eprintln!("monitor: event not published: {e}");
    }
}

/// The signer of `name` and the key if `typed` is the private key the trust file lists for
/// that operator.
fn operator_signer(trust: &Trust, name: &str, typed: &str) -> Option<(Signer, SecretKey)> {
    let secret = SecretKey::from_hex(typed.trim())?;
    let signer = Signer::new_run(name, trust.room().clone(), &secret).ok()?;
    trust
        .is_operator_key(name, &signer.public_key())
        .then_some((signer, secret))
}

fn valid_operator_name(name: &str) -> bool {
    messages::NodeName::new(name).is_ok()
}

async fn login(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    Json(login): Json<Login>,
) -> Response {
    if !same_origin(&headers, false) {
        return cross_origin();
    }
    let Some(trust) = &app.trust else {
        return refuse(
            StatusCode::FORBIDDEN,
            "this monitor has no trust file: it is read-only",
        );
    };
    let name = login.operator.trim();
    if !valid_operator_name(name) {
        return refuse(
            StatusCode::BAD_REQUEST,
            "an operator name of the room's trust file (1 to 48 of a-z, 0-9, - and _)",
        );
    }
    {
        let mut failures = app.failures.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((count, since)) = failures.get(name).copied() {
            if since.elapsed() >= SIGN_IN_PAUSE {
                failures.remove(name);
            } else if count >= SIGN_IN_ATTEMPTS {
                drop(failures);
                log_action(&app, name, "sign-in refused (too many failed sign-ins)");
                return refuse(
                    StatusCode::TOO_MANY_REQUESTS,
                    &format!("{SIGN_IN_ATTEMPTS} failed sign-ins as {name}: try again in a minute"),
                );
            }
        }
    }
    // With accounts, the password only: a key typed into the page is not the room's way.
    let signer = match (&app.accounts, &login.password, &login.key) {
        (Some(accounts), Some(password), _) => {
            let (accounts, who, password) = (accounts.clone(), name.to_owned(), password.clone());
            // Argon2id takes tens of milliseconds of a CPU: not on the page's threads.
            let opened = tokio::task::spawn_blocking(move || accounts.open(&who, &password))
                .await
                .ok()
                .flatten();
            opened.and_then(|secret| operator_signer(trust, name, &secret.to_hex()))
        }
        (None, _, Some(key)) => operator_signer(trust, name, key),
        _ => None,
    };
    let Some((signer, secret)) = signer else {
        app.failures
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .entry(name.to_owned())
            .or_insert((0, Instant::now()))
            .0 += 1;
        let what = sign_in_with(&app);
        log_action(
            &app,
            name,
            &format!("sign-in refused (not that operator's {what})"),
        );
        return refuse(
            StatusCode::FORBIDDEN,
            &format!("not the {what} of an operator of this room by that name"),
        );
    };
    let commands = match app
        .bus
        .publisher_as(&app.bus.names().command(), Arc::new(signer))
    {
        Ok(commands) => commands,
        Err(e) => return refuse(StatusCode::SERVICE_UNAVAILABLE, &e.to_string()),
    };
    let token = match random_token() {
        Ok(token) => token,
        Err(e) => return refuse(StatusCode::INTERNAL_SERVER_ERROR, &e.to_string()),
    };
    app.sessions
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .insert(
            token.clone(),
            Arc::new(OperatorSession {
                name: name.to_owned(),
                commands,
                expires: Instant::now() + SESSION_LENGTH,
                secret,
            }),
        );
    app.failures
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .remove(name);
    log_action(&app, name, "signed in");
    // Over HTTPS the cookie goes over HTTPS alone.
    let secure = if app.https { "; Secure" } else { "" };
    let cookie = format!(
        "{SESSION_COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/; Max-Age={}{secure}",
        SESSION_LENGTH.as_secs()
    );
    let mut response = Json(json!({"ok": true, "operator": name})).into_response();
    if let Ok(value) = HeaderValue::from_str(&cookie) {
        response.headers_mut().insert(header::SET_COOKIE, value);
    }
    response
}

async fn logout(State(app): State<Arc<App>>, headers: HeaderMap) -> Response {
    if !same_origin(&headers, false) {
        return cross_origin();
    }
    if let Some(name) = operator_of(&app, &headers) {
        app.sessions
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .retain(|_, who| who.name != name);
        log_action(&app, &name, "signed out");
    }
    let cookie = format!("{SESSION_COOKIE}=; Max-Age=0; HttpOnly; SameSite=Strict; Path=/");
    let mut response = Json(json!({"ok": true})).into_response();
    if let Ok(value) = HeaderValue::from_str(&cookie) {
        response.headers_mut().insert(header::SET_COOKIE, value);
    }
    response
}

#[derive(Deserialize)]
struct CommandRequest {
    command: String,
}

async fn command(
    State(app): State<Arc<App>>,
    SignedIn(operator): SignedIn,
    Json(request): Json<CommandRequest>,
) -> Response {
    let name = operator.name.clone();
    let command = match request.command.as_str() {
        "arm" => Command::Arm,
        "disarm" => Command::Disarm,
        "set_reference" => Command::SetReference,
        "reset_latch" => Command::ResetLatch,
        other => {
            return refuse(
                StatusCode::BAD_REQUEST,
                &format!("unknown command {other:?}: arm, disarm, set_reference, reset_latch"),
            );
        }
    };
    if let Err(e) = nodekit::issue_command(&operator.commands, &name, command) {
        return refuse(StatusCode::SERVICE_UNAVAILABLE, &e.to_string());
    }
    log_action(&app, &name, &format!("sent {}", request.command));
    Json(json!({"ok": true})).into_response()
}

async fn session_status(State(app): State<Arc<App>>, headers: HeaderMap) -> Response {
    if !may_view(&app, &headers) {
        return sign_in_first();
    }
    Json(app.runs.status()).into_response()
}

async fn session_start(
    State(app): State<Arc<App>>,
    SignedIn(operator): SignedIn,
    Json(options): Json<crate::session::Options>,
) -> Response {
    let what = format!(
        "started a treatment session ({} s{})",
        options.treatment_s,
        if options.no_subject {
            ", no subject calibration"
        } else {
            ""
        }
    );
    match app.runs.start(&operator.name, &operator.secret, options) {
        Ok(()) => {
            log_action(&app, &operator.name, &what);
            Json(json!({"ok": true})).into_response()
        }
        Err(why) => refuse(StatusCode::CONFLICT, &why),
    }
}

#[derive(Deserialize)]
struct Answer {
    yes: bool,
}

async fn session_answer(
    State(app): State<Arc<App>>,
    SignedIn(operator): SignedIn,
    Json(answer): Json<Answer>,
) -> Response {
    match app.runs.answer(&operator.name, answer.yes) {
        Ok(question) => {
            let word = if answer.yes { "yes" } else { "no" };
            log_action(
                &app,
                &operator.name,
                &messages::bounded_text(format!("answered {word}: {question}")),
            );
            Json(json!({"ok": true})).into_response()
        }
        Err(why) => refuse(StatusCode::CONFLICT, &why),
    }
}

/// Stops the session at once and disarms the room, as the operator who stops it.
async fn session_stop(State(app): State<Arc<App>>, SignedIn(operator): SignedIn) -> Response {
    if let Err(why) = app.runs.stop(&operator.name) {
        return refuse(StatusCode::CONFLICT, &why);
    }
    let disarmed = nodekit::issue_command(&operator.commands, &operator.name, Command::Disarm);
    let what = match &disarmed {
        Ok(_) => "stopped the treatment session; sent disarm".to_owned(),
        Err(e) => format!("stopped the treatment session; disarm not sent: {e}"),
    };
    log_action(&app, &operator.name, &messages::bounded_text(what.clone()));
    match disarmed {
        Ok(_) => Json(json!({"ok": true})).into_response(),
        Err(_) => refuse(StatusCode::SERVICE_UNAVAILABLE, &what),
    }
}

/// 32 random bytes as hex.
fn random_token() -> std::io::Result<String> {
    use std::io::Read;
    let mut bytes = [0u8; 32];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

fn sign_in_first() -> Response {
    refuse(
        StatusCode::FORBIDDEN,
        "sign in as an operator first: off loopback the monitor shows nothing without",
    )
}

async fn recordings(State(app): State<Arc<App>>, headers: HeaderMap) -> Response {
    if !may_view(&app, &headers) {
        return sign_in_first();
    }
    // Asking the recorder blocks for its answer: off the async threads.
    let listing = app.clone();
    match tokio::task::spawn_blocking(move || listing.reviews.list()).await {
        Ok(Ok(mut list)) => {
            list["ok"] = json!(true);
            list["dir"] = json!(app.reviews.dir_text());
            Json(list).into_response()
        }
        Ok(Err(e)) => refuse(StatusCode::NOT_FOUND, &format!("{e:#}")),
        Err(e) => refuse(StatusCode::INTERNAL_SERVER_ERROR, &e.to_string()),
    }
}

#[derive(Deserialize)]
struct Open {
    name: String,
}

async fn review_open(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    Json(open): Json<Open>,
) -> Response {
    if !same_origin(&headers, false) {
        return cross_origin();
    }
    if !may_view(&app, &headers) {
        return sign_in_first();
    }
    match app.reviews.open(&open.name) {
        Ok(()) => Json(json!({"ok": true})).into_response(),
        Err(e) => refuse(StatusCode::BAD_REQUEST, &format!("{e:#}")),
    }
}

async fn review_status(State(app): State<Arc<App>>, headers: HeaderMap) -> Response {
    if !may_view(&app, &headers) {
        return sign_in_first();
    }
    Json(app.reviews.status()).into_response()
}

#[derive(Deserialize)]
struct At {
    t: i64,
}

async fn review_at(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    Query(at): Query<At>,
) -> Response {
    if !may_view(&app, &headers) {
        return sign_in_first();
    }
    match app.reviews.at(at.t) {
        Some(moment) => Json(moment).into_response(),
        None => refuse(StatusCode::NOT_FOUND, "no recording is open"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_an_operators_own_key_signs_in_as_that_operator() {
        let room = Room::new("r").unwrap_or_else(|e| panic!("{e}"));
        let key = SecretKey::from_bytes([3; 32]);
        let public = Signer::new("ann", room.clone(), &key, 0).public_key();
        let mut trust = Trust::new(room.clone());
        trust.add(
            "ann",
            messages::Role::Operator,
            public,
            vec!["command".into()],
        );
        trust.add("solver", messages::Role::Node, public, vec!["gaze".into()]);
        assert!(operator_signer(&trust, "ann", &key.to_hex()).is_some_and(|(_, k)| k == key));
        assert!(operator_signer(&trust, "ann", &format!(" {}\n", key.to_hex())).is_some());
        let other = SecretKey::from_bytes([4; 32]).to_hex();
        assert!(operator_signer(&trust, "ann", &other).is_none());
        assert!(
            operator_signer(&trust, "bob", &key.to_hex()).is_none(),
            "another name"
        );
        assert!(
            operator_signer(&trust, "solver", &key.to_hex()).is_none(),
            "a node"
        );
        assert!(operator_signer(&trust, "ann", "not hex").is_none());
    }

    #[test]
    fn only_the_pages_own_origin_passes() {
        let headers = |origin: Option<&str>, host: &str| {
            let mut h = HeaderMap::new();
            h.insert(header::HOST, HeaderValue::from_str(host).unwrap());
            if let Some(o) = origin {
                h.insert(header::ORIGIN, HeaderValue::from_str(o).unwrap());
            }
            h
        };
        assert!(same_origin(
            &headers(Some("https://10.77.2.2:8443"), "10.77.2.2:8443"),
            true
        ));
        assert!(same_origin(
            &headers(Some("http://127.0.0.1:8080"), "127.0.0.1:8080"),
            true
        ));
        assert!(!same_origin(
            &headers(Some("https://evil.example"), "10.77.2.2:8443"),
            true
        ));
        assert!(!same_origin(
            &headers(Some("https://10.77.2.2:8443"), "10.77.2.2:9999"),
            true
        ));
        assert!(!same_origin(&headers(Some("null"), "10.77.2.2:8443"), true));
        assert!(
            !same_origin(&headers(None, "10.77.2.2:8443"), true),
            "a WebSocket needs one"
        );
        assert!(
            same_origin(&headers(None, "10.77.2.2:8443"), false),
            "curl's POST has none"
        );
    }

    #[test]
    fn operator_names_are_plain() {
        assert!(valid_operator_name("therapist-1"));
        assert!(!valid_operator_name(""));
        assert!(!valid_operator_name("<script>"));
        assert!(!valid_operator_name(&"x".repeat(49)));
    }
}
