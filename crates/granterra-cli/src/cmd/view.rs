//! `granterra view SCENE`: a winit window with a wgpu surface, a fly camera and an egui overlay
//! (frame rate, frame time, triangles, levels, camera position, a shadows toggle). Where there
//! is no display or no window can be made, it runs the scene headless instead and says so.
//!
//! Controls: W/A/S/D move, Q or Ctrl down, E or Space up, Shift faster; hold the right mouse
//! button (the cursor is captured) to look around; P follows the scene's camera path again;
//! Escape closes the window.

use std::collections::{HashSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use glam::Vec3;
use granterra_core::heightfield::Heightfield;
use granterra_core::scene::Scene;
use granterra_gpu::camera::Camera;
use granterra_gpu::clipmap::{ClipmapOptions, ClipmapRenderer};
use granterra_gpu::{ContextOptions, GpuContext};
use winit::application::ApplicationHandler;
use winit::dpi::LogicalSize;
use winit::event::{DeviceEvent, DeviceId, ElementState, MouseButton, WindowEvent};
use winit::event_loop::{ActiveEventLoop, ControlFlow, EventLoop};
use winit::keyboard::{KeyCode, PhysicalKey};
use winit::window::{CursorGrabMode, Window, WindowId};

use super::run::{RunFlags, Settings, inputs_of, run_scene};
use super::scenario::{FRAME_S, Scenario};
use super::world_run::{AnyWorld, WorldLayer};
use granterra_gpu::render::Compositing;

/// `granterra view SCENE [flags]`.
#[derive(Debug, clap::Args)]
pub struct ViewArgs {
    /// The scene TOML file.
    pub scene: PathBuf,
    /// The flags of `run`, used when there is no display and the scene runs headless; with a
    /// window, `--seconds S` closes it after S seconds.
    #[command(flatten)]
    pub flags: RunFlags,
}

/// Why the window could not be shown.
#[derive(Debug)]
pub enum WindowError {
    /// No window could be made (no display, no surface, no adapter for it): fall back.
    Unavailable(String),
    /// Something failed while the window ran.
    Failed(anyhow::Error),
}

/// Whether a display server is named in the environment.
pub fn display_available() -> bool {
    let set = |k: &str| std::env::var_os(k).is_some_and(|v| !v.is_empty());
    set("DISPLAY") || set("WAYLAND_DISPLAY")
}

/// Entry point of `granterra view`.
pub fn main(args: ViewArgs) -> Result<()> {
    let scene = Scene::load(&args.scene)?;
    view_or_headless(scene, &args.flags, "view")
}

/// Opens the window, or (no display, or `--headless`) runs headless under out/<name>/,
/// printing which and why.
pub fn view_or_headless(scene: Scene, flags: &RunFlags, verb: &str) -> Result<()> {
    let name = scene.name();
    let default_out = Path::new("out").join(&name);
    let headless = |scene: Scene, why: &str| -> Result<()> {
        let settings = Settings::resolve(&scene, flags, default_out.clone())?;
        if let Some(p) = &flags.screenshot {
            println!(
                "no window: --screenshot {} is not written (the headless run writes frame PNGs)",
                p.display()
            );
        }
        println!(
            "{why}: `granterra {verb}` runs headless, writing frames, metrics and plots under {}/",
            settings.out.display()
        );
        let inputs = inputs_of(&scene);
        run_scene(scene, &settings, &inputs)
    };
    if flags.headless || flags.no_render {
        return headless(scene, "headless run asked for");
    }
    if !display_available() {
        return headless(
            scene,
            "no display found (neither DISPLAY nor WAYLAND_DISPLAY is set)",
        );
    }
    match run_window(scene.clone(), flags) {
        Ok(()) => Ok(()),
        Err(WindowError::Unavailable(why)) => {
            headless(scene, &format!("no window could be opened ({why})"))
        }
        Err(WindowError::Failed(e)) => Err(e),
    }
}

/// Runs the window until it is closed.
pub fn run_window(scene: Scene, flags: &RunFlags) -> Result<(), WindowError> {
    if let Some(path) = &flags.screenshot {
        if path.exists() && !flags.force {
            return Err(WindowError::Failed(anyhow::anyhow!(
                "{}: --screenshot would overwrite an existing file (add --force)",
                path.display()
            )));
        }
    }
    let event_loop = EventLoop::new().map_err(|e| WindowError::Unavailable(e.to_string()))?;
    event_loop.set_control_flow(ControlFlow::Poll);
    if let Some(s) = flags.shrink {
        if !(s.is_finite() && s > 0.0 && s <= 1.0) {
            return Err(WindowError::Failed(anyhow::anyhow!(
                "--shrink: {s} is not a fraction in (0, 1]"
            )));
        }
    }
    let world = super::world_run::is_world_scene(&scene).then(|| WorldSetup {
        scene: scene.clone(),
        backend: flags.backend,
        shrink: flags.shrink.unwrap_or(1.0),
        compositing: flags.compositing,
    });
    // The scenario gives the terrain, the camera and (for `[[block]]` set-ups) the simulation;
    // a scene with objects or patches is driven by its world instead.
    let scenario = Scenario::new(scene, flags.backend).map_err(WindowError::Failed)?;
    let mut app = App {
        scenario: Some(scenario),
        world,
        shadows: flags.shadows,
        close_after_s: flags.seconds,
        screenshot: flags.screenshot.clone(),
        size: match (flags.width, flags.height) {
            (Some(w), Some(h)) => (w, h),
            _ => (1280, 720),
        },
        state: None,
        error: None,
        closing: false,
    };
    event_loop
        .run_app(&mut app)
        .map_err(|e| WindowError::Unavailable(e.to_string()))?;
    if let Some(v) = &app.state {
        println!("{}", v.summary());
    }
    match app.error {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// What the window needs to build a scene's world once it has its device.
struct WorldSetup {
    scene: Scene,
    backend: super::scenario::Backend,
    shrink: f32,
    compositing: Compositing,
}

struct App {
    scenario: Option<Scenario>,
    world: Option<WorldSetup>,
    shadows: bool,
    close_after_s: Option<f64>,
    /// Where to save the last frame drawn (`--screenshot`).
    screenshot: Option<PathBuf>,
    size: (u32, u32),
    state: Option<Viewer>,
    error: Option<WindowError>,
    /// The window is closing (the last frame is drawn once).
    closing: bool,
}

impl App {
    /// Closes the window: draws a last frame, saved to `--screenshot` when one was asked for.
    fn finish(&mut self, event_loop: &ActiveEventLoop) {
        if self.state.is_none() {
            event_loop.exit();
            return;
        }
        if self.closing {
            return;
        }
        self.closing = true;
        let shot = self.screenshot.clone();
        if let Some(v) = &mut self.state {
            if let Err(e) = v.redraw(shot.as_deref()) {
                self.error = Some(WindowError::Failed(e));
            } else if let Some(p) = &shot {
                println!("saved the last frame to {}", p.display());
            }
        }
        event_loop.exit();
    }
}

impl ApplicationHandler for App {
    fn resumed(&mut self, event_loop: &ActiveEventLoop) {
        if self.state.is_some() {
            return;
        }
        let Some(scenario) = self.scenario.take() else {
            return;
        };
        match Viewer::new(
            event_loop,
            scenario,
            self.world.take(),
            self.shadows,
            self.size,
        ) {
            Ok(v) => self.state = Some(v),
            Err(e) => {
                self.error = Some(e);
                event_loop.exit();
            }
        }
    }

    fn window_event(&mut self, event_loop: &ActiveEventLoop, _id: WindowId, event: WindowEvent) {
        let Some(v) = &mut self.state else {
            return;
        };
        let consumed = v.egui_state.on_window_event(&v.window, &event).consumed;
        match event {
            WindowEvent::CloseRequested => {
                self.finish(event_loop);
            }
            WindowEvent::Resized(size) => v.resize(size.width, size.height),
            WindowEvent::KeyboardInput { event, .. } => {
                if let PhysicalKey::Code(code) = event.physical_key {
                    if code == KeyCode::Escape && event.state == ElementState::Pressed {
                        self.finish(event_loop);
                        return;
                    }
                    if consumed && event.state == ElementState::Pressed {
                        return;
                    }
                    v.key(code, event.state == ElementState::Pressed);
                }
            }
            WindowEvent::MouseInput { state, button, .. }
                if button == MouseButton::Right
                    && !(consumed && state == ElementState::Pressed) =>
            {
                v.set_looking(state == ElementState::Pressed);
            }
            WindowEvent::Focused(false) => {
                v.keys.clear();
                v.set_looking(false);
            }
            WindowEvent::RedrawRequested => {
                let last = self
                    .close_after_s
                    .is_some_and(|limit| v.started.elapsed().as_secs_f64() >= limit);
                if last {
                    self.finish(event_loop);
                    return;
                }
                if let Err(e) = v.redraw(None) {
                    self.error = Some(WindowError::Failed(e));
                    event_loop.exit();
                }
            }
            _ => {}
        }
    }

    fn device_event(&mut self, _el: &ActiveEventLoop, _id: DeviceId, event: DeviceEvent) {
        if let (Some(v), DeviceEvent::MouseMotion { delta }) = (&mut self.state, event) {
            if v.looking {
                v.fly.look(delta.0 as f32, delta.1 as f32);
                v.follow_path = false;
            }
        }
    }

    fn about_to_wait(&mut self, _el: &ActiveEventLoop) {
        if let Some(v) = &self.state {
            v.window.request_redraw();
        }
    }
}

/// A fly camera: position, yaw and pitch.
#[derive(Debug, Clone, Copy)]
struct FlyCamera {
    eye: Vec3,
    /// Radians from +x towards +z.
    yaw: f32,
    /// Radians above the horizon.
    pitch: f32,
    /// Metres per second at normal speed.
    speed: f32,
}

impl FlyCamera {
    fn from_camera(c: &Camera, speed: f32) -> Self {
        let f = c.forward();
        Self {
            eye: c.eye,
            yaw: f.z.atan2(f.x),
            pitch: f.y.clamp(-1.0, 1.0).asin(),
            speed,
        }
    }
    fn forward(&self) -> Vec3 {
        Vec3::new(
            self.yaw.cos() * self.pitch.cos(),
            self.pitch.sin(),
            self.yaw.sin() * self.pitch.cos(),
        )
    }
    fn look(&mut self, dx: f32, dy: f32) {
        const RAD_PER_PIXEL: f32 = 0.003;
        self.yaw += dx * RAD_PER_PIXEL;
        self.pitch = (self.pitch - dy * RAD_PER_PIXEL).clamp(-1.55, 1.55);
    }
    fn step(&mut self, keys: &HashSet<KeyCode>, dt: f32) -> bool {
        let flat = Vec3::new(self.yaw.cos(), 0.0, self.yaw.sin());
        let right = Vec3::new(-self.yaw.sin(), 0.0, self.yaw.cos());
        let mut d = Vec3::ZERO;
        let k = |c| keys.contains(&c);
        if k(KeyCode::KeyW) {
            d += flat;
        }
        if k(KeyCode::KeyS) {
            d -= flat;
        }
        if k(KeyCode::KeyD) {
            d += right;
        }
        if k(KeyCode::KeyA) {
            d -= right;
        }
        if k(KeyCode::KeyE) || k(KeyCode::Space) {
            d += Vec3::Y;
        }
        if k(KeyCode::KeyQ) || k(KeyCode::ControlLeft) || k(KeyCode::ControlRight) {
            d -= Vec3::Y;
        }
        if d == Vec3::ZERO {
            return false;
        }
        let fast = if k(KeyCode::ShiftLeft) || k(KeyCode::ShiftRight) {
            5.0
        } else {
            1.0
        };
        self.eye += d.normalize() * self.speed * fast * dt;
        true
    }
    fn camera(&self, template: &Camera) -> Camera {
        Camera {
            eye: self.eye,
            target: self.eye + self.forward(),
            ..*template
        }
    }
}

struct Viewer {
    window: Arc<Window>,
    surface: wgpu::Surface<'static>,
    config: wgpu::SurfaceConfiguration,
    /// The sRGB view format the terrain renders into (egui draws into the plain format).
    srgb_format: wgpu::TextureFormat,
    ctx: GpuContext,
    depth_view: wgpu::TextureView,
    renderer: ClipmapRenderer,
    shadows: bool,
    egui_ctx: egui::Context,
    egui_state: egui_winit::State,
    egui_renderer: egui_wgpu::Renderer,
    scenario: Scenario,
    /// The world of a scene with objects or patches, and what draws it.
    world: Option<(AnyWorld, WorldLayer)>,
    compositing: Compositing,
    fly: FlyCamera,
    follow_path: bool,
    keys: HashSet<KeyCode>,
    looking: bool,
    started: Instant,
    last: Instant,
    sim_debt_s: f64,
    frame_ms: VecDeque<f64>,
    upload_bytes: u64,
    /// Frames drawn since the window opened.
    frames_drawn: u64,
    /// The world's drawing statistics of the last frame.
    last_world: Option<String>,
}

impl Viewer {
    fn new(
        event_loop: &ActiveEventLoop,
        scenario: Scenario,
        world: Option<WorldSetup>,
        shadows: bool,
        size: (u32, u32),
    ) -> Result<Self, WindowError> {
        let unavailable = |e: &dyn std::fmt::Display| WindowError::Unavailable(e.to_string());
        let title = format!("granterra: {}", scenario.scene.name());
        let attrs = Window::default_attributes()
            .with_title(title)
            .with_inner_size(LogicalSize::new(size.0, size.1));
        let window = Arc::new(
            event_loop
                .create_window(attrs)
                .map_err(|e| unavailable(&e))?,
        );
        let mut desc = wgpu::InstanceDescriptor::new_with_display_handle(Box::new(
            event_loop.owned_display_handle(),
        ));
        desc.backends = wgpu::Backends::all();
        let instance = wgpu::Instance::new(desc.with_env());
        let surface = instance
            .create_surface(window.clone())
            .map_err(|e| unavailable(&e))?;
        let ctx = GpuContext::for_surface(instance, &surface, &ContextOptions::default())
            .map_err(|e| unavailable(&e))?;
        let phys = window.inner_size();
        let caps = surface.get_capabilities(&ctx.adapter);
        let base = caps
            .formats
            .iter()
            .copied()
            .find(|f| {
                matches!(
                    f,
                    wgpu::TextureFormat::Bgra8Unorm
                        | wgpu::TextureFormat::Rgba8Unorm
                        | wgpu::TextureFormat::Bgra8UnormSrgb
                        | wgpu::TextureFormat::Rgba8UnormSrgb
                )
            })
            .or_else(|| caps.formats.first().copied())
            .ok_or_else(|| unavailable(&"the surface supports no format"))?;
        let plain = base.remove_srgb_suffix();
        let srgb_format = plain.add_srgb_suffix();
        // COPY_SRC where the surface allows it, for `--screenshot`.
        let usage =
            wgpu::TextureUsages::RENDER_ATTACHMENT | (caps.usages & wgpu::TextureUsages::COPY_SRC);
        let config = wgpu::SurfaceConfiguration {
            usage,
            format: plain,
            width: phys.width.max(1),
            height: phys.height.max(1),
            present_mode: wgpu::PresentMode::AutoVsync,
            desired_maximum_frame_latency: 2,
            alpha_mode: caps
                .alpha_modes
                .first()
                .copied()
                .unwrap_or(wgpu::CompositeAlphaMode::Auto),
            view_formats: vec![srgb_format],
            color_space: wgpu::SurfaceColorSpace::Auto,
        };
        surface.configure(&ctx.device, &config);
        let depth_view = make_depth(&ctx, config.width, config.height);
        let renderer =
            make_renderer(&ctx, &scenario.hf, srgb_format, shadows).map_err(WindowError::Failed)?;
        let egui_ctx = egui::Context::default();
        egui_ctx.set_fonts(overlay_fonts());
        let egui_state = egui_winit::State::new(
            egui_ctx.clone(),
            egui::ViewportId::ROOT,
            &window,
            Some(window.scale_factor() as f32),
            None,
            Some(ctx.device.limits().max_texture_dimension_2d as usize),
        );
        let egui_renderer =
            egui_wgpu::Renderer::new(&ctx.device, plain, egui_wgpu::RendererOptions::default());
        let compositing = world
            .as_ref()
            .map_or(Compositing::default(), |w| w.compositing);
        let world = match world {
            Some(w) => {
                let aw = AnyWorld::new(&w.scene, w.backend, w.shrink, true, Some(&ctx))
                    .map_err(WindowError::Failed)?;
                let layer = WorldLayer::new(&ctx, &renderer, &aw, w.compositing)
                    .map_err(WindowError::Failed)?;
                Some((aw, layer))
            }
            None => None,
        };
        let cam0 = scenario.camera_at(0.0);
        let span = {
            let e = scenario.hf.extent();
            e[0].max(e[1]).max(1.0)
        };
        let fly = FlyCamera::from_camera(&cam0, (span / 20.0).max(2.0));
        let follow_path = !scenario.scene.camera.path.is_empty();
        let now = Instant::now();
        Ok(Self {
            window,
            surface,
            config,
            srgb_format,
            ctx,
            depth_view,
            renderer,
            shadows,
            egui_ctx,
            egui_state,
            egui_renderer,
            scenario,
            world,
            compositing,
            fly,
            follow_path,
            keys: HashSet::new(),
            looking: false,
            started: now,
            last: now,
            sim_debt_s: 0.0,
            frame_ms: VecDeque::new(),
            upload_bytes: 0,
            frames_drawn: 0,
            last_world: None,
        })
    }

    /// Copies a drawn surface texture back and writes it as an RGBA PNG.
    fn save_frame(&self, texture: &wgpu::Texture, path: &Path) -> Result<()> {
        if !self.config.usage.contains(wgpu::TextureUsages::COPY_SRC) {
            anyhow::bail!(
                "{}: this window's surface cannot be copied from (no COPY_SRC)",
                path.display()
            );
        }
        let mut bytes = granterra_gpu::readback::read_texture_layer(&self.ctx, texture, 0, 4)?;
        if matches!(
            self.config.format,
            wgpu::TextureFormat::Bgra8Unorm | wgpu::TextureFormat::Bgra8UnormSrgb
        ) {
            for px in bytes.chunks_exact_mut(4) {
                px.swap(0, 2);
            }
        }
        let (w, h) = (texture.width(), texture.height());
        let mut img = image::RgbaImage::from_raw(w, h, bytes)
            .ok_or_else(|| anyhow::anyhow!("{}: frame read back short", path.display()))?;
        for px in img.pixels_mut() {
            px.0[3] = 255;
        }
        img.save(path)
            .with_context(|| format!("{}: cannot write the screenshot", path.display()))?;
        Ok(())
    }

    /// One line on the window's run, printed when it closes.
    fn summary(&self) -> String {
        let secs = self.started.elapsed().as_secs_f64();
        let sim_t = match &self.world {
            Some((w, _)) => w.time_s(),
            None => self.scenario.time_s(),
        };
        let mut line = format!(
            "window closed: {} frames drawn in {secs:.1} s ({:.1} fps), {sim_t:.2} s simulated, adapter {}",
            self.frames_drawn,
            self.frames_drawn as f64 / secs.max(1e-9),
            self.ctx.adapter_name()
        );
        if let Some(w) = &self.last_world {
            line += &format!(", {w}");
        }
        line
    }

    fn resize(&mut self, w: u32, h: u32) {
        if w == 0 || h == 0 {
            return;
        }
        self.config.width = w;
        self.config.height = h;
        self.surface.configure(&self.ctx.device, &self.config);
        self.depth_view = make_depth(&self.ctx, w, h);
    }

    fn key(&mut self, code: KeyCode, pressed: bool) {
        if pressed {
            if code == KeyCode::KeyP && !self.scenario.scene.camera.path.is_empty() {
                self.follow_path = true;
            }
            self.keys.insert(code);
        } else {
            self.keys.remove(&code);
        }
    }

    fn set_looking(&mut self, on: bool) {
        if on == self.looking {
            return;
        }
        self.looking = on;
        if on {
            let grabbed = self
                .window
                .set_cursor_grab(CursorGrabMode::Locked)
                .or_else(|_| self.window.set_cursor_grab(CursorGrabMode::Confined));
            if grabbed.is_ok() {
                self.window.set_cursor_visible(false);
            }
        } else {
            let _ = self.window.set_cursor_grab(CursorGrabMode::None);
            self.window.set_cursor_visible(true);
        }
    }

    /// Draws a frame; with `capture`, also saves it there as a PNG before presenting it.
    fn redraw(&mut self, capture: Option<&Path>) -> Result<()> {
        let now = Instant::now();
        let dt = (now - self.last).as_secs_f64().min(0.25);
        self.last = now;
        self.frame_ms.push_back(dt * 1e3);
        while self.frame_ms.len() > 60 {
            self.frame_ms.pop_front();
        }

        // The world advances in 20 ms frames, at most a few per drawn frame.
        self.sim_debt_s += dt;
        let mut events = Vec::new();
        let mut steps = 0;
        while self.sim_debt_s >= FRAME_S && steps < 4 {
            match &mut self.world {
                Some((w, _)) => {
                    w.step(self.fly.eye);
                }
                None => {
                    self.scenario.step(&mut events);
                }
            }
            self.sim_debt_s -= FRAME_S;
            steps += 1;
        }
        self.sim_debt_s = self.sim_debt_s.min(FRAME_S);

        if self.fly.step(&self.keys, dt as f32) {
            self.follow_path = false;
        }
        let sim_t = match &self.world {
            Some((w, _)) => w.time_s(),
            None => self.scenario.time_s(),
        };
        let template = self.scenario.camera_at(sim_t);
        if self.follow_path {
            let speed = self.fly.speed;
            self.fly = FlyCamera::from_camera(&template, speed);
        }
        let camera = self.fly.camera(&template);
        let aspect = self.config.width as f32 / self.config.height.max(1) as f32;
        let up = match &mut self.world {
            Some((w, layer)) => {
                layer.sync_terrain(w)?;
                self.renderer
                    .update(&self.ctx, &mut layer.mirror, &camera, aspect)
            }
            None => self
                .renderer
                .update(&self.ctx, &mut self.scenario.hf, &camera, aspect),
        };
        self.upload_bytes = up.bytes_uploaded;
        let world_stats = match &mut self.world {
            Some((w, layer)) => Some(layer.prepare(&self.ctx, &self.renderer, w)?.1),
            None => None,
        };

        let frame = match self.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(t)
            | wgpu::CurrentSurfaceTexture::Suboptimal(t) => t,
            wgpu::CurrentSurfaceTexture::Outdated | wgpu::CurrentSurfaceTexture::Lost => {
                self.surface.configure(&self.ctx.device, &self.config);
                return Ok(());
            }
            _ => return Ok(()),
        };
        let srgb_view = frame.texture.create_view(&wgpu::TextureViewDescriptor {
            format: Some(self.srgb_format),
            ..Default::default()
        });
        let plain_view = frame.texture.create_view(&Default::default());
        let mut enc = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("view frame"),
            });
        match &self.world {
            Some((_, layer)) => {
                layer
                    .scene
                    .render(&mut enc, &self.renderer, &srgb_view, &self.depth_view)
            }
            None => self.renderer.render(&mut enc, &srgb_view, &self.depth_view),
        }

        // The overlay.
        let raw = self.egui_state.take_egui_input(&self.window);
        let mut shadows = self.shadows;
        let mut follow = self.follow_path;
        let stats = self.renderer.stats();
        let mean_ms = self.frame_ms.iter().sum::<f64>() / self.frame_ms.len().max(1) as f64;
        let particles = self
            .scenario
            .lab
            .as_ref()
            .map(|l| l.sim().state().particles.len());
        let world_line = world_stats.map(|st| {
            format!(
                "patches drawn: {}   particles drawn: {}   objects: {}",
                st.patches_drawn, st.particles_drawn, st.objects_drawn
            )
        });
        self.last_world.clone_from(&world_line);
        let has_path = !self.scenario.scene.camera.path.is_empty();
        let adapter = self.ctx.adapter_name().to_owned();
        let eye = camera.eye;
        let upload = self.upload_bytes;
        let mut output = self.egui_ctx.run_pass(raw, |ctx| {
            egui::Window::new("granterra")
                .default_pos([12.0, 12.0])
                .resizable(false)
                .show(ctx, |ui| {
                    ui.label(format!(
                        "{:.1} fps   {:.2} ms per frame",
                        1000.0 / mean_ms.max(1e-3),
                        mean_ms
                    ));
                    ui.label(format!("triangles: {}", stats.triangles_per_frame));
                    ui.label(format!(
                        "levels: {} (finest drawn {}), n = {}",
                        stats.levels, stats.finest_drawn_level, stats.n
                    ));
                    ui.label(format!(
                        "camera: ({:.1}, {:.1}, {:.1}) m",
                        eye.x, eye.y, eye.z
                    ));
                    ui.label(format!("simulated time: {sim_t:.2} s"));
                    if let Some(n) = particles {
                        ui.label(format!("particles: {n}"));
                    }
                    if let Some(l) = &world_line {
                        ui.label(l.as_str());
                    }
                    ui.label(format!("uploaded this frame: {upload} B"));
                    ui.label(format!("adapter: {adapter}"));
                    ui.checkbox(&mut shadows, "shadows");
                    if has_path {
                        ui.checkbox(&mut follow, "follow the camera path (P)");
                    }
                    ui.small("WASD move, Q/E down/up, Shift fast, right mouse look");
                });
        });
        self.follow_path = follow;
        self.egui_state
            .handle_platform_output(&self.window, output.platform_output);
        let prims = self
            .egui_ctx
            .tessellate(output.shapes, output.pixels_per_point);
        let screen = egui_wgpu::ScreenDescriptor {
            size_in_pixels: [self.config.width, self.config.height],
            pixels_per_point: output.pixels_per_point,
        };
        // Every texture delta must be applied (egui checks that none is dropped).
        let mut textures = std::mem::take(&mut output.textures_delta);
        for (id, deltas) in textures.set.drain() {
            for delta in deltas {
                self.egui_renderer
                    .update_texture(&self.ctx.device, &self.ctx.queue, id, &delta);
            }
        }
        let extra = self.egui_renderer.update_buffers(
            &self.ctx.device,
            &self.ctx.queue,
            &mut enc,
            &prims,
            &screen,
        );
        {
            let mut pass = enc
                .begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("egui overlay"),
                    color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                        view: &plain_view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Load,
                            store: wgpu::StoreOp::Store,
                        },
                    })],
                    ..Default::default()
                })
                .forget_lifetime();
            self.egui_renderer.render(&mut pass, &prims, &screen);
        }
        for id in textures.free.drain() {
            self.egui_renderer.free_texture(&id);
        }
        self.ctx
            .queue
            .submit(extra.into_iter().chain([enc.finish()]));
        if let Some(path) = capture {
            self.save_frame(&frame.texture, path)?;
        }
        self.frames_drawn += 1;
        self.window.pre_present_notify();
        self.ctx.queue.present(frame);
        self.ctx.check()?;

        if shadows != self.shadows {
            self.shadows = shadows;
            let hf = match &self.world {
                Some((_, layer)) => &layer.mirror,
                None => &self.scenario.hf,
            };
            self.renderer = make_renderer(&self.ctx, hf, self.srgb_format, shadows)?;
            // The particles and objects share the clipmap's bindings: rebuild them with it.
            if let Some((w, layer)) = &mut self.world {
                *layer = WorldLayer::new(&self.ctx, &self.renderer, w, self.compositing)?;
            }
        }
        Ok(())
    }
}

/// The overlay's fonts: DejaVu Sans, embedded (egui is built without its default fonts).
fn overlay_fonts() -> egui::FontDefinitions {
    let mut fonts = egui::FontDefinitions::empty();
    fonts.font_data.insert(
        "dejavu".to_owned(),
        Arc::new(egui::FontData::from_static(crate::plots::FONT)),
    );
    for family in [egui::FontFamily::Proportional, egui::FontFamily::Monospace] {
        fonts.families.insert(family, vec!["dejavu".to_owned()]);
    }
    fonts
}

fn make_renderer(
    ctx: &GpuContext,
    hf: &Heightfield,
    color_format: wgpu::TextureFormat,
    shadows: bool,
) -> Result<ClipmapRenderer> {
    let options = ClipmapOptions {
        shadows,
        color_format,
        depth_format: wgpu::TextureFormat::Depth32Float,
        ..Default::default()
    };
    ClipmapRenderer::new(ctx, hf, &options).context("the clipmap renderer")
}

fn make_depth(ctx: &GpuContext, w: u32, h: u32) -> wgpu::TextureView {
    ctx.device
        .create_texture(&wgpu::TextureDescriptor {
            label: Some("view depth"),
            size: wgpu::Extent3d {
                width: w.max(1),
                height: h.max(1),
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Depth32Float,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        })
        .create_view(&Default::default())
}
