//! Recorded input for the viewer: what the user did, frame by frame, as JSON.
//!
//! ```json
//! { "format": "vkdeform-replay", "version": 1, "window": [384, 384],
//!   "events": [ { "frame": 1, "kind": "cursor", "x": 190.0, "y": 170.0 },
//!               { "frame": 1, "kind": "button", "button": "left", "pressed": true },
//!               { "frame": 2, "kind": "cursor", "x": 230.0, "y": 170.0 },
//!               { "frame": 3, "kind": "button", "button": "left", "pressed": false },
//!               { "frame": 4, "kind": "key", "key": "S" },
//!               { "frame": 5, "kind": "key", "key": "Escape" } ] }
//! ```
//!
//! Events are keyed by frame, not by time, so a replay does the same on a fast GPU and on
//! lavapipe. Cursor positions are window pixels (origin top left) of a window of `window` size.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

pub const FORMAT: &str = "vkdeform-replay";
pub const VERSION: u32 = 1;

/// The keys the viewer knows (names as in the replay file).
pub const KEYS: [&str; 10] = ["R", "L", "M", "G", "Backspace", "S", "H", "Escape", "Alt", "AltUp"];

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Button {
    Left,
    Right,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Input {
    /// The cursor moved to window pixel (x, y).
    Cursor {
        x: f32,
        y: f32,
    },
    Button {
        button: Button,
        pressed: bool,
    },
    /// Wheel lines (positive: towards the screen, zoom in).
    Wheel {
        lines: f32,
    },
    /// A key press (`KEYS`; "Alt" and "AltUp" hold and release Alt).
    Key {
        key: String,
    },
    /// The window was resized to (width, height); a replay asks the window for that size.
    Resize {
        width: u32,
        height: u32,
    },
}

// (`deny_unknown_fields` does not combine with `flatten`; the tag and field names are still
// checked: an unknown kind or a missing field is an error.)
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Event {
    pub frame: u64,
    #[serde(flatten)]
    pub input: Input,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Replay {
    pub format: String,
    pub version: u32,
    /// The window's inner size when recording started.
    pub window: [u32; 2],
    pub events: Vec<Event>,
}

impl Replay {
    pub fn new(window: [u32; 2]) -> Self {
        Self { format: FORMAT.into(), version: VERSION, window, events: Vec::new() }
    }

    /// Parses and checks a replay; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self> {
        let r: Replay = serde_json::from_str(text)
            .map_err(|e| Error::input("--replay", format!("{origin}: not a vkdeform replay: {e}")))?;
        r.check(origin)?;
        Ok(r)
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::parse(&text, &path.display().to_string())
    }

    fn check(&self, origin: &str) -> Result<()> {
        let bad = |m: String| Err(Error::input("--replay", format!("{origin}: {m}")));
        if self.format != FORMAT || self.version != VERSION {
            return bad(format!(
                "format `{}` version {} (expected `{FORMAT}` version {VERSION})",
                self.format, self.version
            ));
        }
        let size_ok = |w: u32, h: u32| (16..=8192).contains(&w) && (16..=8192).contains(&h);
        if !size_ok(self.window[0], self.window[1]) {
            return bad(format!("window {:?} must be 16 to 8192 pixels a side", self.window));
        }
        let mut last = 0;
        for (i, e) in self.events.iter().enumerate() {
            if e.frame < last {
                return bad(format!("event {i} is for frame {} after frame {last}: frames must not decrease", e.frame));
            }
            if e.frame > 1_000_000 {
                return bad(format!("event {i}: frame {} is beyond a million", e.frame));
            }
            last = e.frame;
            match &e.input {
                Input::Cursor { x, y } if !(x.is_finite() && y.is_finite()) => {
                    return bad(format!("event {i}: cursor ({x}, {y}) is not finite"))
                }
                Input::Wheel { lines } if !lines.is_finite() || lines.abs() > 1000.0 => {
                    return bad(format!("event {i}: wheel {lines} lines"))
                }
                Input::Key { key } if !KEYS.contains(&key.as_str()) => {
                    return bad(format!("event {i}: unknown key `{key}` (known: {})", KEYS.join(", ")))
                }
                Input::Resize { width, height } if !size_ok(*width, *height) => {
                    return bad(format!("event {i}: resize to {width}x{height}"))
                }
                _ => {}
            }
        }
        Ok(())
    }

    /// The last frame with an event (0 when there are none).
    pub fn last_frame(&self) -> u64 {
        self.events.last().map(|e| e.frame).unwrap_or(0)
    }

    pub fn to_json(&self) -> Result<Vec<u8>> {
        serde_json::to_vec_pretty(self).map_err(|e| Error::Check(format!("replay to JSON: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_replay_round_trips_and_bad_ones_name_the_problem() {
        let mut r = Replay::new([320, 240]);
        r.events.push(Event { frame: 1, input: Input::Cursor { x: 10.0, y: 20.0 } });
        r.events.push(Event { frame: 1, input: Input::Button { button: Button::Left, pressed: true } });
        r.events.push(Event { frame: 3, input: Input::Key { key: "S".into() } });
        let text = String::from_utf8(r.to_json().unwrap()).unwrap();
        assert_eq!(Replay::parse(&text, "t").unwrap(), r);
        assert_eq!(r.last_frame(), 3);
        let cases = [
            (text.replace("\"S\"", "\"Q\""), "unknown key `Q`"),
            (text.replace("\"frame\": 3", "\"frame\": 0"), "frames must not decrease"),
            (text.replace("320", "3"), "must be 16 to 8192"),
            (text.replace("vkdeform-replay", "other"), "format `other`"),
            (text.replace("\"x\": 10.0", "\"x\": NaN"), "not a vkdeform replay"),
            (text[..text.len() / 2].to_string(), "not a vkdeform replay"),
            (text.replace("\"kind\": \"cursor\"", "\"kind\": \"teleport\""), "not a vkdeform replay"),
        ];
        for (bad, want) in cases {
            let e = Replay::parse(&bad, "t").unwrap_err().to_string();
            assert!(e.contains(want) && e.starts_with("--replay"), "{want}: {e}");
        }
    }
}
