//! The viewer's winit event handling: window events become the viewer's `Input`s (replayable),
//! and each redraw runs one frame.

use std::time::Instant;

use winit::application::ApplicationHandler;
use winit::event::{ElementState, MouseButton, MouseScrollDelta, WindowEvent};
use winit::event_loop::{ActiveEventLoop, ControlFlow};
use winit::keyboard::{Key, NamedKey};
use winit::window::WindowId;

use super::replay::{Button, Input};
use super::App;

fn key_name(key: &Key) -> Option<&'static str> {
    match key {
        Key::Named(NamedKey::Backspace) => Some("Backspace"),
        Key::Named(NamedKey::Escape) => Some("Escape"),
        Key::Character(c) => match c.to_uppercase().as_str() {
            "R" => Some("R"),
            "L" => Some("L"),
            "M" => Some("M"),
            "G" => Some("G"),
            "S" => Some("S"),
            "H" => Some("H"),
            _ => None,
        },
        _ => None,
    }
}

impl ApplicationHandler for App {
    fn resumed(&mut self, event_loop: &ActiveEventLoop) {
        if self.live.is_some() {
            return;
        }
        if let Err(e) = self.open(event_loop) {
            self.fail(e, event_loop);
            return;
        }
        self.started = Instant::now();
        self.live.as_ref().expect("open").window.request_redraw();
    }

    fn window_event(&mut self, event_loop: &ActiveEventLoop, _id: WindowId, event: WindowEvent) {
        let replaying = self.replay.is_some();
        let live_input = |app: &mut App, i: Input| {
            if !replaying {
                app.pending.push(i);
                app.dirty = true;
            }
        };
        match event {
            WindowEvent::CloseRequested => event_loop.exit(),
            WindowEvent::Resized(_) => self.dirty = true,
            WindowEvent::CursorMoved { position, .. } => {
                live_input(self, Input::Cursor { x: position.x as f32, y: position.y as f32 })
            }
            WindowEvent::MouseInput { state, button, .. } => {
                let button = match button {
                    MouseButton::Left => Button::Left,
                    MouseButton::Right => Button::Right,
                    _ => return,
                };
                live_input(self, Input::Button { button, pressed: state == ElementState::Pressed });
            }
            WindowEvent::MouseWheel { delta, .. } => {
                let lines = match delta {
                    MouseScrollDelta::LineDelta(_, y) => y,
                    MouseScrollDelta::PixelDelta(p) => (p.y / 40.0) as f32,
                };
                live_input(self, Input::Wheel { lines });
            }
            WindowEvent::ModifiersChanged(m) => {
                let alt = m.state().alt_key();
                if alt != self.alt {
                    live_input(self, Input::Key { key: if alt { "Alt" } else { "AltUp" }.into() });
                }
            }
            WindowEvent::KeyboardInput { event, .. } => {
                if event.state == ElementState::Pressed && !event.repeat {
                    if let Some(k) = key_name(&event.logical_key) {
                        live_input(self, Input::Key { key: k.into() });
                    }
                }
            }
            WindowEvent::RedrawRequested => {
                if self.live.is_none() {
                    return;
                }
                self.dirty = false;
                if let Err(e) = self.frame(event_loop) {
                    self.fail(e, event_loop);
                }
            }
            _ => {}
        }
    }

    fn about_to_wait(&mut self, event_loop: &ActiveEventLoop) {
        let Some(live) = &self.live else { return };
        // A replay runs frame after frame; live, a frame is drawn when something changed or
        // a drag or orbit is under way.
        let busy = self.replay.is_some() || self.dirty || self.left || self.right;
        if busy {
            live.window.request_redraw();
            event_loop.set_control_flow(ControlFlow::Poll);
        } else {
            event_loop.set_control_flow(ControlFlow::Wait);
        }
    }
}
