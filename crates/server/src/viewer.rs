//! `GET /viewer`: one self-contained page that posts a scene to `/predict` on this server and
//! draws the answer (road, vehicles, areas by weight, sampled trajectories, TTLC densities,
//! redraws). The example request bodies are built in; nothing is loaded from elsewhere, and
//! the Content-Security-Policy holds the page to that.

use std::sync::OnceLock;

use axum::http::header;
use axum::response::{Html, IntoResponse};

const PAGE: &str = include_str!("viewer.html");

/// The examples the page offers, by the name shown in its menu.
const EXAMPLES: [(&str, &str); 2] = [
    (
        "request.json (1 target)",
        include_str!("../../../examples/request.json"),
    ),
    (
        "request16.json (16 targets)",
        include_str!("../../../examples/request16.json"),
    ),
];

/// Scripts, styles and requests only from the page itself and this server.
const CSP: &str = "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; \
                   connect-src 'self'; img-src 'self' data:; base-uri 'none'; form-action 'none'; \
                   frame-ancestors 'none'";

/// The page with the examples inlined (built once).
pub fn page() -> &'static str {
    static PAGE_WITH_EXAMPLES: OnceLock<String> = OnceLock::new();
    PAGE_WITH_EXAMPLES.get_or_init(|| {
        let examples: serde_json::Map<String, serde_json::Value> = EXAMPLES
            .iter()
            .filter_map(|(name, text)| Some((name.to_string(), serde_json::from_str(text).ok()?)))
            .collect();
        // `<` escaped so that no example can close the <script> element it sits in.
        let json = serde_json::Value::Object(examples)
            .to_string()
            .replace('<', "\\u003c");
        PAGE.replace("/*EXAMPLES*/", &json)
    })
}

/// The handler of `GET /viewer`.
pub async fn get() -> impl IntoResponse {
    ([(header::CONTENT_SECURITY_POLICY, CSP)], Html(page()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_example_is_inlined_as_json() {
        let page = page();
        let start = page.find(r#"id="examples">"#).expect("examples element") + 14;
        let end = start + page[start..].find("</script>").expect("closed");
        let examples: serde_json::Value = serde_json::from_str(&page[start..end]).expect("JSON");
        for (name, _) in EXAMPLES {
            assert!(examples[name]["scene"]["vehicles"].is_array(), "{name}");
        }
    }
}
