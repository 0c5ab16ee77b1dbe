//! The operators' console: static files compiled into the binary, so the station needs
//! nothing else at run time (no build step, no network). `web/` holds them; uPlot is vendored
//! under `web/vendor/uplot/` with its licence, which is served too.

use super::AppState;
use axum::http::header;
use axum::response::IntoResponse;
use utoipa_axum::{router::OpenApiRouter, routes};

fn file(mime: &'static str, body: &'static str) -> impl IntoResponse {
    ([(header::CONTENT_TYPE, mime), (header::CACHE_CONTROL, "no-cache")], body)
}

/// One handler per file, each with its OpenAPI entry.
macro_rules! static_file {
    ($name:ident, $path:literal, $mime:literal, $file:literal, $doc:literal) => {
        #[doc = $doc]
        #[utoipa::path(get, path = $path, tag = "dashboard", security(()), responses((status = 200, description = $doc, content_type = $mime)))]
        async fn $name() -> impl IntoResponse {
            file(concat!($mime, "; charset=utf-8"), include_str!(concat!("../../../web/", $file)))
        }
    };
}

static_file!(index, "/", "text/html", "index.html", "The console.");
static_file!(app_js, "/app.js", "text/javascript", "app.js", "The console's script (its entry module).");
static_file!(
    state_js,
    "/state.js",
    "text/javascript",
    "state.js",
    "The console's state, shared by its modules."
);
static_file!(
    socket_js,
    "/socket.js",
    "text/javascript",
    "socket.js",
    "The console's live stream (the WebSocket)."
);
static_file!(view_js, "/view.js", "text/javascript", "view.js", "The console's view of the station.");
static_file!(controls_js, "/controls.js", "text/javascript", "controls.js", "The console's controls.");
static_file!(
    missions_js,
    "/missions.js",
    "text/javascript",
    "missions.js",
    "The console's missions and runs."
);
static_file!(plots_js, "/plots.js", "text/javascript", "plots.js", "The console's plots.");
static_file!(events_js, "/events.js", "text/javascript", "events.js", "The console's event log.");
static_file!(strip_js, "/strip.js", "text/javascript", "strip.js", "The console's strip zoom.");
static_file!(
    alarm_sound_js,
    "/alarm_sound.js",
    "text/javascript",
    "alarm_sound.js",
    "The console's alarm sound."
);
static_file!(
    mission_form_js,
    "/mission_form.js",
    "text/javascript",
    "mission_form.js",
    "The console's new-mission form."
);
static_file!(
    observations_js,
    "/observations.js",
    "text/javascript",
    "observations.js",
    "The console's observations by chainage."
);
static_file!(
    common_js,
    "/common.js",
    "text/javascript",
    "common.js",
    "What the console and the report share."
);
static_file!(style_css, "/style.css", "text/css", "style.css", "The style sheet.");
static_file!(
    report_html,
    "/report.html",
    "text/html",
    "report.html",
    "A run's report (`?run=ID`), printable to A4."
);
static_file!(report_js, "/report.js", "text/javascript", "report.js", "The report's script.");
static_file!(
    uplot_js,
    "/vendor/uplot/uPlot.iife.min.js",
    "text/javascript",
    "vendor/uplot/uPlot.iife.min.js",
    "uPlot 1.6.32."
);
static_file!(
    uplot_css,
    "/vendor/uplot/uPlot.min.css",
    "text/css",
    "vendor/uplot/uPlot.min.css",
    "uPlot's style sheet."
);
static_file!(
    uplot_license,
    "/vendor/uplot/LICENSE",
    "text/plain",
    "vendor/uplot/LICENSE",
    "uPlot's licence (MIT)."
);

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(index))
        .routes(routes!(app_js))
        .routes(routes!(state_js))
        .routes(routes!(socket_js))
        .routes(routes!(view_js))
        .routes(routes!(controls_js))
        .routes(routes!(missions_js))
        .routes(routes!(plots_js))
        .routes(routes!(events_js))
        .routes(routes!(observations_js))
        .routes(routes!(mission_form_js))
        .routes(routes!(alarm_sound_js))
        .routes(routes!(strip_js))
        .routes(routes!(common_js))
        .routes(routes!(style_css))
        .routes(routes!(report_html))
        .routes(routes!(report_js))
        .routes(routes!(uplot_js))
        .routes(routes!(uplot_css))
        .routes(routes!(uplot_license))
}
