//! Drawing frames: ray-cast each sub-pixel sample onto the floor, the simulators' top plates
//! and any occluder, then blur and add sensor noise.

use super::lens::CameraModel;
use super::tag36h11;
use rig_api::planar::{BodyKinematics, SplitMix64};
use testbed_config::vision::{Marker, TAG36H11_CELLS, VisionConfig};

/// Grey levels of the scene's surfaces.
const FLOOR_GREY: f32 = 70.0;
const PLATE_GREY: f32 = 200.0;
const WHITE_GREY: f32 = 235.0;
const BLACK_GREY: f32 = 20.0;
const OCCLUDER_GREY: f32 = 40.0;
/// White margin around a floor marker, in marker cells.
const FLOOR_PAD_CELLS: f64 = 1.5;

/// How frames are degraded.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderSettings {
    /// One-sigma sensor noise, grey levels.
    pub noise_sigma_grey: f64,
    /// One-sigma optical blur, px (0 for none).
    pub blur_sigma_px: f64,
    /// Sub-pixel samples per pixel side (anti-aliasing).
    pub supersampling: u32,
    /// Time samples across the exposure (motion blur); 1 freezes the scene at mid-exposure.
    pub exposure_samples: u32,
    /// Exposure time, s.
    pub exposure_s: f64,
    /// Seed of the sensor noise.
    pub seed: u64,
}

/// One simulator at mid-exposure, in the floor frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimulatorView {
    /// Simulator id, as in the vision config.
    pub id: u8,
    /// Position, m.
    pub x_m: f64,
    /// Position, m.
    pub y_m: f64,
    /// Heading, rad.
    pub heading_rad: f64,
    /// Velocity, m/s (motion blur).
    pub vx_m_s: f64,
    /// Velocity, m/s.
    pub vy_m_s: f64,
    /// Yaw rate, rad/s.
    pub yaw_rate_rad_s: f64,
}

impl SimulatorView {
    /// A simulator in the motion `body` gives it.
    pub fn moving(id: u8, body: &BodyKinematics) -> Self {
        SimulatorView {
            id,
            x_m: body.position_m[0],
            y_m: body.position_m[1],
            heading_rad: body.heading_rad,
            vx_m_s: body.velocity_m_s[0],
            vy_m_s: body.velocity_m_s[1],
            yaw_rate_rad_s: body.rate_rad_s,
        }
    }

    /// A simulator at rest.
    pub fn at_rest(id: u8, x_m: f64, y_m: f64, heading_rad: f64) -> Self {
        SimulatorView {
            id,
            x_m,
            y_m,
            heading_rad,
            vx_m_s: 0.0,
            vy_m_s: 0.0,
            yaw_rate_rad_s: 0.0,
        }
    }
}

/// A dark disc between the camera and the floor (a person's arm, a hose).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Occluder {
    /// Centre, floor frame, m.
    pub centre_m: [f64; 2],
    /// Radius, m.
    pub radius_m: f64,
    /// Height above the floor, m.
    pub height_m: f64,
}

/// A rendered 8-bit grey frame, row-major.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GreyFrame {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// `width * height` grey levels.
    pub pixels: Vec<u8>,
}

/// Why a renderer cannot be built.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RenderError {
    /// A setting is out of range.
    #[error("render setting {0} is out of range")]
    BadSetting(&'static str),
    /// A marker id is beyond the carried 36h11 table.
    #[error("marker id {0} is not in the 36h11 table this renderer carries")]
    UnknownTag(u32),
    /// Part of the image does not look at anything (a ray cannot be traced).
    #[error("pixel ({0}, {1}) cannot be undistorted with this lens")]
    LensOutOfRange(u32, u32),
}

/// A marker ready to draw: its cells and its placement.
#[derive(Clone, Debug)]
struct DrawnMarker {
    cells: [[bool; tag36h11::CELLS]; tag36h11::CELLS],
    centre: [f64; 2],
    cos: f64,
    sin: f64,
    size: f64,
}

impl DrawnMarker {
    fn new(m: &Marker) -> Result<Self, RenderError> {
        let (sin, cos) = m.rotation_deg.to_radians().sin_cos();
        Ok(DrawnMarker {
            cells: tag36h11::cells(m.id).ok_or(RenderError::UnknownTag(m.id))?,
            centre: m.position_m,
            cos,
            sin,
            size: m.size_m,
        })
    }

    /// Grey level at a point of the marker's parent frame, or `None` off the marker and pad.
    fn shade(&self, p: [f64; 2], pad_cells: f64) -> Option<f32> {
        let d = [p[0] - self.centre[0], p[1] - self.centre[1]];
        let a = self.cos * d[0] + self.sin * d[1];
        let b = -self.sin * d[0] + self.cos * d[1];
        let cell = self.size / f64::from(TAG36H11_CELLS);
        let half = self.size / 2.0;
        let col = floor((a + half) / cell);
        let row = floor((half - b) / cell);
        let n = f64::from(TAG36H11_CELLS);
        if (0.0..n).contains(&col) && (0.0..n).contains(&row) {
            let white = self.cells[row as usize][col as usize];
            return Some(if white { WHITE_GREY } else { BLACK_GREY });
        }
        let pad = half + pad_cells * cell;
        (pad_cells > 0.0 && a.abs() <= pad && b.abs() <= pad).then_some(WHITE_GREY)
    }
}

#[derive(Clone, Debug)]
struct DrawnSimulator {
    id: u8,
    height: f64,
    plate_half: f64,
    markers: Vec<DrawnMarker>,
}

/// Margin, m, by which a pixel corner must clear an edge for the test to trust its side.
/// Rounding in the ray casts is some 1e-15 m; a pixel is some 5 mm across.
const EDGE_MARGIN_M: f64 = 1e-9;

/// Which surface of a plate a point lies on, exactly enough to say that a pixel whose four
/// corners agree has all its samples there: for each marker in turn, the cell it is in, or
/// which of the eight convex regions around the marker holds it (7 bits a marker), with the
/// grey level the renderer shades that surface; `None` within `EDGE_MARGIN_M` of any edge or
/// for more than 9 markers.
type Surface = Option<(u64, f32)>;

impl DrawnSimulator {
    fn surface(&self, body: [f64; 2]) -> Surface {
        let inner = self.plate_half - EDGE_MARGIN_M;
        if body[0].abs() > inner || body[1].abs() > inner || self.markers.len() > 9 {
            return None;
        }
        let n = f64::from(TAG36H11_CELLS);
        let mut code = 0u64;
        let mut grey = None;
        for (k, m) in self.markers.iter().enumerate() {
            let d = [body[0] - m.centre[0], body[1] - m.centre[1]];
            let a = m.cos * d[0] + m.sin * d[1];
            let b = -m.sin * d[0] + m.cos * d[1];
            let cell = m.size / n;
            let half = m.size / 2.0;
            let col = (a + half) / cell;
            let row = (half - b) / cell;
            let margin = EDGE_MARGIN_M / cell;
            let (c, r) = (floor(col), floor(row));
            // Near a cell edge (the marker's own edges included) a pixel may straddle it.
            let near = |x: f64, f: f64| x - f < margin || f + 1.0 - x < margin;
            if near(col, c) || near(row, r) {
                return None;
            }
            let band = |x: f64| {
                if x < 0.0 {
                    0
                } else if x < n {
                    1
                } else {
                    2
                }
            };
            let region = if band(c) == 1 && band(r) == 1 {
                if grey.is_none() {
                    let white = m.cells[r as usize][c as usize];
                    grey = Some(if white { WHITE_GREY } else { BLACK_GREY });
                }
                1 + r as u64 * 8 + c as u64
            } else {
                65 + band(c) * 3 + band(r)
            };
            code |= region << (7 * k);
        }
        Some((code, grey.unwrap_or(PLATE_GREY)))
    }
}

/// A pixel corner on a plate: where, in the plate's body frame, and on which surface.
#[derive(Clone, Copy, Debug)]
struct PlateCorner {
    body: [f64; 2],
    surface: Surface,
}

/// Whether any sample of a pixel with these corners (`None`: not cast onto the plate's plane)
/// can land on a plate of half-size `half`: not when all four lie beyond one side.
fn reaches(quad: [Option<PlateCorner>; 4], half: f64) -> bool {
    let [Some(a), Some(b), Some(c), Some(d)] = quad else {
        return true;
    };
    let lim = half + EDGE_MARGIN_M;
    let [a, b, c, d] = [a.body, b.body, c.body, d.body];
    let min_x = a[0].min(b[0]).min(c[0]).min(d[0]);
    let max_x = a[0].max(b[0]).max(c[0]).max(d[0]);
    let min_y = a[1].min(b[1]).min(c[1]).min(d[1]);
    let max_y = a[1].max(b[1]).max(c[1]).max(d[1]);
    min_x <= lim && max_x >= -lim && min_y <= lim && max_y >= -lim
}

/// A simulator's placement at one instant.
#[derive(Clone, Copy, Debug)]
struct Placement {
    x: f64,
    y: f64,
    cos: f64,
    sin: f64,
}

/// The overhead camera renderer.
#[derive(Debug)]
pub struct CameraRenderer {
    camera: CameraModel,
    settings: RenderSettings,
    /// Ideal normalised image point at every pixel corner, `(width + 1) x (height + 1)`.
    corner_rays: Vec<[f64; 2]>,
    floor_markers: Vec<DrawnMarker>,
    simulators: Vec<DrawnSimulator>,
    /// The empty floor with its markers, already anti-aliased.
    background: Vec<f32>,
    /// `background` after the optical blur: what every pixel away from the windows shows.
    blurred_background: Vec<f32>,
    /// The unblurred frame being drawn: `background` everywhere but the windows of the frame
    /// in progress, which are restored from `background` once the frame is out.
    work: Vec<f32>,
    /// Pixels of `work` already shaded in the frame in progress (the exposure's windows of one
    /// simulator overlap).
    shaded: Vec<bool>,
    /// Normalised blur kernel, `2 * blur_radius + 1` taps (one tap of 1 when there is no blur).
    kernel: Vec<f32>,
    blur_radius: usize,
    /// Unit Gaussian sensor noise for every pixel, drawn once from the seed (empty without
    /// noise); each frame reads it at a fresh random offset and sign (see `NoiseDraw`).
    noise_field: Vec<f32>,
    rng: SplitMix64,
    scratch: Vec<f32>,
    window_scratch: Vec<f32>,
    corner_scratch: Vec<Option<PlateCorner>>,
}

/// Where one frame reads the pre-drawn noise field.
///
/// Pixel `i` (row-major) of the frame gets `sign * sigma * field[(i + offset) % len]`. The
/// field holds one independent unit Gaussian per pixel, so within a frame the noise is, as
/// when drawn afresh, independent, zero-mean and of the configured sigma at every pixel. From
/// one frame to the next a pixel reads another entry of the field (the offsets differ unless
/// a 1 in `width * height` draw repeats), so its noise is uncorrelated over time too. What is
/// shared between frames is only the whole pattern, shifted along the rows by an unknown
/// amount and perhaps negated; the tracker works on each frame alone (it thresholds and fits
/// corners in one image and never differences frames), so it cannot tell.
#[derive(Clone, Copy, Debug)]
struct NoiseDraw {
    offset: usize,
    scale: f32,
}

impl CameraRenderer {
    /// A renderer for the camera and markers of `config`, seen through `camera`.
    pub fn new(
        config: &VisionConfig,
        camera: CameraModel,
        settings: RenderSettings,
    ) -> Result<Self, RenderError> {
        if settings.supersampling == 0 || settings.supersampling > 16 {
            return Err(RenderError::BadSetting("supersampling"));
        }
        if settings.exposure_samples == 0 || settings.exposure_samples > 64 {
            return Err(RenderError::BadSetting("exposure_samples"));
        }
        if !(settings.noise_sigma_grey >= 0.0 && settings.noise_sigma_grey.is_finite()) {
            return Err(RenderError::BadSetting("noise_sigma_grey"));
        }
        if !(settings.blur_sigma_px >= 0.0 && settings.blur_sigma_px <= 10.0) {
            return Err(RenderError::BadSetting("blur_sigma_px"));
        }
        if !(settings.exposure_s >= 0.0 && settings.exposure_s.is_finite()) {
            return Err(RenderError::BadSetting("exposure_s"));
        }
        let (w, h) = (camera.lens.width_px, camera.lens.height_px);
        let mut corner_rays = Vec::with_capacity(((w + 1) * (h + 1)) as usize);
        for j in 0..=h {
            for i in 0..=w {
                let px = [f64::from(i) - 0.5, f64::from(j) - 0.5];
                let ideal = camera
                    .lens
                    .undistort(camera.lens.from_pixel(px))
                    .ok_or(RenderError::LensOutOfRange(i, j))?;
                corner_rays.push(ideal);
            }
        }
        let floor_markers = config
            .floor_markers
            .iter()
            .map(DrawnMarker::new)
            .collect::<Result<Vec<_>, _>>()?;
        let simulators = config
            .simulators
            .iter()
            .map(|s| {
                Ok(DrawnSimulator {
                    id: s.id,
                    height: s.marker_height_m,
                    plate_half: s.plate_half_size_m,
                    markers: s
                        .markers
                        .iter()
                        .map(DrawnMarker::new)
                        .collect::<Result<Vec<_>, _>>()?,
                })
            })
            .collect::<Result<Vec<_>, RenderError>>()?;
        let rng = SplitMix64::new(settings.seed);
        let mut renderer = CameraRenderer {
            camera,
            settings,
            corner_rays,
            floor_markers,
            simulators,
            background: Vec::new(),
            blurred_background: Vec::new(),
            work: Vec::new(),
            shaded: Vec::new(),
            kernel: Vec::new(),
            blur_radius: 0,
            noise_field: Vec::new(),
            rng,
            scratch: Vec::new(),
            window_scratch: Vec::new(),
            corner_scratch: Vec::new(),
        };
        (renderer.kernel, renderer.blur_radius) = blur_kernel(renderer.settings.blur_sigma_px);
        renderer.background = renderer.draw_background();
        let mut blurred = renderer.background.clone();
        renderer.blur(&mut blurred);
        renderer.blurred_background = blurred;
        renderer.work = renderer.background.clone();
        renderer.shaded = vec![false; renderer.background.len()];
        if renderer.settings.noise_sigma_grey > 0.0 {
            let rng = &mut renderer.rng;
            renderer.noise_field = (0..renderer.background.len())
                .map(|_| rng.gaussian() as f32)
                .collect();
        }
        Ok(renderer)
    }

    /// The camera the frames are drawn through (the ground truth).
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// Render one frame of the simulators (ids not in the config are ignored) with the given
    /// occluders.
    ///
    /// Only the windows around the simulators and occluders are drawn: each is ray-cast into
    /// the unblurred floor, blurred over the window grown by the blur's reach, and written over
    /// the floor blurred once at construction. Away from the windows the floor is static, so
    /// its blurred pixels are those of a full-frame blur; inside them the blur reads the same
    /// pixels in the same order, so the frame before noise equals the full-frame render's bit
    /// for bit (`render_reference`, tested in `tests/camera_render.rs`). Sensor noise covers the
    /// whole frame, read from a field drawn once (`NoiseDraw`).
    pub fn render(&mut self, views: &[SimulatorView], occluders: &[Occluder]) -> GreyFrame {
        let (times, placed, regions) = self.scene(views, occluders);
        let mut work = std::mem::take(&mut self.work);
        let mut shaded = std::mem::take(&mut self.shaded);
        let mut corners = std::mem::take(&mut self.corner_scratch);
        for &region in &regions {
            self.shade_window(
                &mut work,
                region,
                &placed,
                occluders,
                &times,
                &mut shaded,
                &mut corners,
            );
        }
        self.corner_scratch = corners;
        let noise = self.noise_draw();
        let mut pixels = Vec::with_capacity(work.len());
        quantise_frame(
            &self.blurred_background,
            &self.noise_field,
            noise,
            &mut pixels,
        );
        let (w, h) = (self.camera.lens.width_px, self.camera.lens.height_px);
        let reach = self.blur_radius as u32;
        let mut out = std::mem::take(&mut self.window_scratch);
        let mut tmp = std::mem::take(&mut self.scratch);
        for &[u0, v0, u1, v1] in &regions {
            let window = [
                u0.saturating_sub(reach),
                v0.saturating_sub(reach),
                u1.saturating_add(reach).min(w),
                v1.saturating_add(reach).min(h),
            ];
            self.blur_window(&work, window, &mut tmp, &mut out);
            let [wu0, wv0, wu1, wv1] = window;
            let ww = (wu1 - wu0) as usize;
            for (row, v) in (wv0..wv1).enumerate() {
                let first = v as usize * w as usize + wu0 as usize;
                for (k, &g) in out[row * ww..(row + 1) * ww].iter().enumerate() {
                    let i = first + k;
                    pixels[i] = quantise(g + noise.scale * self.noise_at(noise, i));
                }
            }
        }
        self.window_scratch = out;
        self.scratch = tmp;
        // Put the floor back under the windows for the next frame.
        for &[u0, v0, u1, v1] in &regions {
            for v in v0..v1 {
                let a = v as usize * w as usize + u0 as usize;
                let b = v as usize * w as usize + u1 as usize;
                work[a..b].copy_from_slice(&self.background[a..b]);
                shaded[a..b].fill(false);
            }
        }
        self.work = work;
        self.shaded = shaded;
        GreyFrame {
            width: w,
            height: h,
            pixels,
        }
    }

    /// The frame as [`CameraRenderer::render`] drew it before it kept the blurred floor: the
    /// windows shaded into a copy of the floor, then a full-frame blur, then a fresh Gaussian
    /// draw for every pixel. Kept only to check `render` against and to time it by
    /// (`examples/render_speed.rs`); it uses up this renderer's noise sequence differently, so
    /// a renderer that has run it no longer gives the frames of one that has not.
    #[doc(hidden)]
    pub fn render_reference(
        &mut self,
        views: &[SimulatorView],
        occluders: &[Occluder],
    ) -> GreyFrame {
        let (times, placed, regions) = self.scene(views, occluders);
        let mut image = self.background.clone();
        for region in regions {
            self.shade_region(&mut image, region, &placed, occluders, &times, None);
        }
        self.blur(&mut image);
        let sigma = self.settings.noise_sigma_grey;
        let pixels = image
            .iter()
            .map(|&g| {
                let noisy = f64::from(g) + sigma * self.rng.gaussian();
                noisy.round().clamp(0.0, 255.0) as u8
            })
            .collect();
        GreyFrame {
            width: self.camera.lens.width_px,
            height: self.camera.lens.height_px,
            pixels,
        }
    }

    /// Each simulator's placements across the exposure and the pixel windows to shade.
    #[allow(clippy::type_complexity)]
    fn scene(
        &self,
        views: &[SimulatorView],
        occluders: &[Occluder],
    ) -> (Vec<f64>, Vec<(usize, Vec<Placement>)>, Vec<[u32; 4]>) {
        let times = self.exposure_offsets();
        let placed: Vec<(usize, Vec<Placement>)> = views
            .iter()
            .filter_map(|v| {
                let k = self.simulators.iter().position(|s| s.id == v.id)?;
                let at = times
                    .iter()
                    .map(|&t| {
                        let heading = v.heading_rad + v.yaw_rate_rad_s * t;
                        Placement {
                            x: v.x_m + v.vx_m_s * t,
                            y: v.y_m + v.vy_m_s * t,
                            cos: heading.cos(),
                            sin: heading.sin(),
                        }
                    })
                    .collect();
                Some((k, at))
            })
            .collect();

        let mut regions = Vec::new();
        for (k, at) in &placed {
            let s = &self.simulators[*k];
            let r = s.plate_half * std::f64::consts::SQRT_2;
            for p in at {
                regions.push(self.pixel_box([p.x, p.y, s.height], r));
            }
        }
        for o in occluders {
            regions.push(self.pixel_box([o.centre_m[0], o.centre_m[1], o.height_m], o.radius_m));
        }
        (times, placed, regions.into_iter().flatten().collect())
    }

    /// Where this frame reads the noise field.
    fn noise_draw(&mut self) -> NoiseDraw {
        if self.noise_field.is_empty() {
            return NoiseDraw {
                offset: 0,
                scale: 0.0,
            };
        }
        let r = self.rng.next_u64();
        let sigma = self.settings.noise_sigma_grey as f32;
        NoiseDraw {
            offset: ((r >> 1) % self.noise_field.len() as u64) as usize,
            scale: if r & 1 == 0 { sigma } else { -sigma },
        }
    }

    /// The unit noise pixel `i` reads this frame (0 without noise).
    fn noise_at(&self, noise: NoiseDraw, i: usize) -> f32 {
        let n = self.noise_field.len();
        if n == 0 {
            return 0.0;
        }
        let j = i + noise.offset;
        self.noise_field[if j >= n { j - n } else { j }]
    }

    /// Blur, add noise and quantise a fully drawn image.
    pub(super) fn finish(&mut self, mut image: Vec<f32>) -> GreyFrame {
        self.blur(&mut image);
        let noise = self.noise_draw();
        let mut pixels = Vec::with_capacity(image.len());
        quantise_frame(&image, &self.noise_field, noise, &mut pixels);
        GreyFrame {
            width: self.camera.lens.width_px,
            height: self.camera.lens.height_px,
            pixels,
        }
    }

    /// The blurred pixels of `window` (`[u0, v0, u1, v1)`, row-major into `out`) of the
    /// unblurred image `src`: the same sums, in the same order and with the same clamping at the
    /// image's edges, as [`CameraRenderer::blur`] makes for those pixels.
    fn blur_window(
        &self,
        src: &[f32],
        [u0, v0, u1, v1]: [u32; 4],
        tmp: &mut Vec<f32>,
        out: &mut Vec<f32>,
    ) {
        let w = self.camera.lens.width_px as isize;
        let h = self.camera.lens.height_px as isize;
        let radius = self.blur_radius as isize;
        let (u0, v0, u1, v1) = (u0 as isize, v0 as isize, u1 as isize, v1 as isize);
        let ww = (u1 - u0) as usize;
        // Rows the vertical pass reads.
        let r0 = (v0 - radius).max(0);
        let r1 = (v1 + radius).min(h);
        tmp.clear();
        for y in r0..r1 {
            for x in u0..u1 {
                let mut acc = 0.0;
                for (k, kv) in self.kernel.iter().enumerate() {
                    let xx = (x + k as isize - radius).clamp(0, w - 1);
                    acc += kv * src[(y * w + xx) as usize];
                }
                tmp.push(acc);
            }
        }
        out.clear();
        for y in v0..v1 {
            for x in u0..u1 {
                let mut acc = 0.0;
                for (k, kv) in self.kernel.iter().enumerate() {
                    let yy = (y + k as isize - radius).clamp(0, h - 1);
                    acc += kv * tmp[(yy - r0) as usize * ww + (x - u0) as usize];
                }
                out.push(acc);
            }
        }
    }

    /// Shade every pixel with `shade(ray)`, anti-aliased; `ray` is a floor-frame direction.
    pub(super) fn shade_all(&self, shade: impl Fn([f64; 3]) -> f32) -> Vec<f32> {
        let (w, h) = (self.camera.lens.width_px, self.camera.lens.height_px);
        let n = self.settings.supersampling;
        let mut image = Vec::with_capacity((w * h) as usize);
        for v in 0..h {
            for u in 0..w {
                let mut sum = 0.0f64;
                for sy in 0..n {
                    for sx in 0..n {
                        let fx = (f64::from(sx) + 0.5) / f64::from(n);
                        let fy = (f64::from(sy) + 0.5) / f64::from(n);
                        sum += f64::from(shade(self.ray(u, v, fx, fy)));
                    }
                }
                image.push((sum / f64::from(n * n)) as f32);
            }
        }
        image
    }

    fn exposure_offsets(&self) -> Vec<f64> {
        let n = self.settings.exposure_samples;
        (0..n)
            .map(|k| (f64::from(k) + 0.5) / f64::from(n) - 0.5)
            .map(|f| f * self.settings.exposure_s)
            .collect()
    }

    /// Pixel bounds `[u0, v0, u1, v1)` of a horizontal disc, or `None` if fully off-image.
    fn pixel_box(&self, centre: [f64; 3], radius: f64) -> Option<[u32; 4]> {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for k in 0..16 {
            let a = f64::from(k) * std::f64::consts::TAU / 16.0;
            // The polygon's edges run inside the circle; enlarge to cover it.
            let r = radius / (std::f64::consts::PI / 16.0).cos();
            let p = [centre[0] + r * a.cos(), centre[1] + r * a.sin(), centre[2]];
            let px = self.camera.project(p)?;
            for i in 0..2 {
                lo[i] = lo[i].min(px[i]);
                hi[i] = hi[i].max(px[i]);
            }
        }
        let w = f64::from(self.camera.lens.width_px);
        let h = f64::from(self.camera.lens.height_px);
        let u0 = (lo[0] - 2.0).floor().max(0.0);
        let v0 = (lo[1] - 2.0).floor().max(0.0);
        let u1 = (hi[0] + 3.0).ceil().min(w);
        let v1 = (hi[1] + 3.0).ceil().min(h);
        (u0 < u1 && v0 < v1).then_some([u0 as u32, v0 as u32, u1 as u32, v1 as u32])
    }

    fn shade_region(
        &self,
        image: &mut [f32],
        [u0, v0, u1, v1]: [u32; 4],
        placed: &[(usize, Vec<Placement>)],
        occluders: &[Occluder],
        times: &[f64],
        mut shaded: Option<&mut [bool]>,
    ) {
        let w = self.camera.lens.width_px as usize;
        for v in v0..v1 {
            for u in u0..u1 {
                let i = v as usize * w + u as usize;
                if let Some(done) = shaded.as_deref_mut() {
                    // Every window shades a pixel alike; the first one does it.
                    if std::mem::replace(&mut done[i], true) {
                        continue;
                    }
                }
                image[i] = self.shade_pixel(u, v, placed, occluders, times);
            }
        }
    }

    /// One pixel: the mean of its sub-pixel samples across the exposure.
    fn shade_pixel(
        &self,
        u: u32,
        v: u32,
        placed: &[(usize, Vec<Placement>)],
        occluders: &[Occluder],
        times: &[f64],
    ) -> f32 {
        let n = self.settings.supersampling;
        let samples = f64::from(n * n) * times.len() as f64;
        let mut sum = 0.0f64;
        for (ti, _) in times.iter().enumerate() {
            for sy in 0..n {
                for sx in 0..n {
                    let fx = (f64::from(sx) + 0.5) / f64::from(n);
                    let fy = (f64::from(sy) + 0.5) / f64::from(n);
                    let ray = self.ray(u, v, fx, fy);
                    sum += f64::from(self.shade(ray, placed, ti, occluders));
                }
            }
        }
        (sum / samples) as f32
    }

    /// Shade the pixels of a window that can see a simulator's plate, leaving the rest of the
    /// window as the floor `image` already holds.
    ///
    /// A pixel's samples are bilinear blends of its corners' image points, so their rays are
    /// positive blends of the corners' rays and, on any horizontal plane the rays all reach,
    /// their hits lie in the convex hull of the corners' hits. Where all four corner hits lie
    /// beyond one side of a plate's square (by a nanometre, for rounding), no sample meets
    /// that plate. A pixel no plate can reach sees only the floor, whose anti-aliased value is
    /// the background's: the same samples of the same integer grey levels, summed exactly in
    /// `f64`, over the same count (times the exposure samples, which divides out exactly).
    /// Where, at one exposure sample, a single plate reaches the pixel and all four corners
    /// lie on one of its surfaces (`DrawnSimulator::surface`: the same cell of every marker,
    /// all convex), every sample shades that surface's grey, and the pixel takes it without
    /// casting them. Windows with an occluder over them shade every pixel.
    #[allow(clippy::too_many_arguments)]
    fn shade_window(
        &self,
        image: &mut [f32],
        region: [u32; 4],
        placed: &[(usize, Vec<Placement>)],
        occluders: &[Occluder],
        times: &[f64],
        shaded: &mut [bool],
        corners: &mut Vec<Option<PlateCorner>>,
    ) {
        let [u0, v0, u1, v1] = region;
        let meets = |b: Option<[u32; 4]>| {
            b.is_some_and(|b| b[0] < u1 && u0 < b[2] && b[1] < v1 && v0 < b[3])
        };
        let under_occluder = occluders
            .iter()
            .any(|o| meets(self.pixel_box([o.centre_m[0], o.centre_m[1], o.height_m], o.radius_m)));
        if under_occluder {
            self.shade_region(image, region, placed, occluders, times, Some(shaded));
            return;
        }
        // The plates (exposure sample, simulator) whose windows overlap this one.
        let mut plates = Vec::new();
        for (k, at) in placed {
            let s = &self.simulators[*k];
            let r = s.plate_half * std::f64::consts::SQRT_2;
            for (ti, p) in at.iter().enumerate() {
                if meets(self.pixel_box([p.x, p.y, s.height], r)) {
                    plates.push((ti, *k, *p));
                }
            }
        }
        // Corners of the window's pixels on each plate, `(u1 - u0 + 1) x (v1 - v0 + 1)` per
        // plate.
        let cw = (u1 - u0 + 1) as usize;
        let ch = (v1 - v0 + 1) as usize;
        let stride = self.camera.lens.width_px as usize + 1;
        corners.clear();
        for &(_, k, p) in &plates {
            let s = &self.simulators[k];
            for j in v0..=v1 {
                for i in u0..=u1 {
                    let c = self.corner_rays[j as usize * stride + i as usize];
                    let ray = self.camera.mount.to_floor_direction([c[0], c[1], 1.0]);
                    corners.push(self.hit(ray, s.height).map(|h| {
                        let d = [h[0] - p.x, h[1] - p.y];
                        let body = [p.cos * d[0] + p.sin * d[1], -p.sin * d[0] + p.cos * d[1]];
                        PlateCorner {
                            body,
                            surface: s.surface(body),
                        }
                    }));
                }
            }
        }
        let n = self.settings.supersampling;
        let per_time = f64::from(n * n);
        let samples = per_time * times.len() as f64;
        let w = self.camera.lens.width_px as usize;
        for v in v0..v1 {
            for u in u0..u1 {
                let i = v as usize * w + u as usize;
                if std::mem::replace(&mut shaded[i], true) {
                    continue;
                }
                let (du, dv) = ((u - u0) as usize, (v - v0) as usize);
                let quad = |q: usize| {
                    let at = |a: usize, b: usize| corners[q * cw * ch + (dv + b) * cw + du + a];
                    [at(0, 0), at(1, 0), at(0, 1), at(1, 1)]
                };
                let mut sum = 0.0f64;
                let mut any_plate = false;
                // Exposure samples at which no plate reaches the pixel (at most 64).
                let mut floor_only = 0u64;
                for ti in 0..times.len() {
                    let mut reachable = plates
                        .iter()
                        .enumerate()
                        .filter(|(_, (t, ..))| *t == ti)
                        .filter(|&(q, &(_, k, _))| reaches(quad(q), self.simulators[k].plate_half))
                        .map(|(q, _)| q);
                    let (first, second) = (reachable.next(), reachable.next());
                    if first.is_none() {
                        floor_only |= 1 << ti;
                        continue;
                    }
                    any_plate = true;
                    // One plate, and every corner on one of its surfaces: every sample is.
                    if let (Some(q), None) = (first, second)
                        && let [Some(a), Some(b), Some(c), Some(d)] = quad(q)
                        && let (Some(sa), Some(sb), Some(sc), Some(sd)) =
                            (a.surface, b.surface, c.surface, d.surface)
                        && sa == sb
                        && sa == sc
                        && sa == sd
                    {
                        sum += per_time * f64::from(sa.1);
                        continue;
                    }
                    sum += self.sample_time(u, v, ti, placed, occluders);
                }
                // A pixel no plate reaches keeps the floor's value.
                if !any_plate {
                    continue;
                }
                for ti in (0..times.len()).filter(|ti| floor_only & (1 << ti) != 0) {
                    sum += self.sample_time(u, v, ti, placed, occluders);
                }
                // Sums of whole grey levels are exact in any order, so this is the reference's
                // value.
                image[i] = (sum / samples) as f32;
            }
        }
    }

    /// The sum of pixel `(u, v)`'s sub-pixel samples at exposure sample `ti`.
    fn sample_time(
        &self,
        u: u32,
        v: u32,
        ti: usize,
        placed: &[(usize, Vec<Placement>)],
        occluders: &[Occluder],
    ) -> f64 {
        let n = self.settings.supersampling;
        let mut sum = 0.0f64;
        for sy in 0..n {
            for sx in 0..n {
                let fx = (f64::from(sx) + 0.5) / f64::from(n);
                let fy = (f64::from(sy) + 0.5) / f64::from(n);
                let ray = self.ray(u, v, fx, fy);
                sum += f64::from(self.shade(ray, placed, ti, occluders));
            }
        }
        sum
    }

    /// Floor-frame direction of the ray through a point inside pixel `(u, v)`, by bilinear
    /// interpolation of the ideal image points at the pixel's corners.
    fn ray(&self, u: u32, v: u32, fx: f64, fy: f64) -> [f64; 3] {
        let stride = self.camera.lens.width_px as usize + 1;
        let i = v as usize * stride + u as usize;
        let (a, b) = (self.corner_rays[i], self.corner_rays[i + 1]);
        let (c, d) = (
            self.corner_rays[i + stride],
            self.corner_rays[i + stride + 1],
        );
        let lerp = |k: usize| {
            let top = a[k] + (b[k] - a[k]) * fx;
            let bottom = c[k] + (d[k] - c[k]) * fx;
            top + (bottom - top) * fy
        };
        self.camera
            .mount
            .to_floor_direction([lerp(0), lerp(1), 1.0])
    }

    /// Where a ray meets the horizontal plane at height `z`, if in front of the camera.
    fn hit(&self, ray: [f64; 3], z: f64) -> Option<[f64; 2]> {
        let c = self.camera.mount.centre_m;
        if ray[2].abs() < 1e-12 {
            return None;
        }
        let s = (z - c[2]) / ray[2];
        (s > 0.0).then_some([c[0] + s * ray[0], c[1] + s * ray[1]])
    }

    fn shade(
        &self,
        ray: [f64; 3],
        placed: &[(usize, Vec<Placement>)],
        time_index: usize,
        occluders: &[Occluder],
    ) -> f32 {
        // The highest surface the ray meets wins.
        let mut best: Option<(f64, f32)> = None;
        for o in occluders {
            if let Some(p) = self.hit(ray, o.height_m) {
                let inside = (p[0] - o.centre_m[0]).hypot(p[1] - o.centre_m[1]) <= o.radius_m;
                if inside && best.is_none_or(|(z, _)| o.height_m > z) {
                    best = Some((o.height_m, OCCLUDER_GREY));
                }
            }
        }
        for (k, at) in placed {
            let s = &self.simulators[*k];
            if best.is_some_and(|(z, _)| z >= s.height) {
                continue;
            }
            let (Some(pl), Some(p)) = (at.get(time_index), self.hit(ray, s.height)) else {
                continue;
            };
            let d = [p[0] - pl.x, p[1] - pl.y];
            let body = [
                pl.cos * d[0] + pl.sin * d[1],
                -pl.sin * d[0] + pl.cos * d[1],
            ];
            if body[0].abs() > s.plate_half || body[1].abs() > s.plate_half {
                continue;
            }
            let grey = s
                .markers
                .iter()
                .find_map(|m| m.shade(body, 0.0))
                .unwrap_or(PLATE_GREY);
            best = Some((s.height, grey));
        }
        if let Some((_, grey)) = best {
            return grey;
        }
        self.shade_floor(ray)
    }

    fn shade_floor(&self, ray: [f64; 3]) -> f32 {
        let Some(p) = self.hit(ray, 0.0) else {
            return FLOOR_GREY;
        };
        self.floor_markers
            .iter()
            .find_map(|m| m.shade(p, FLOOR_PAD_CELLS))
            .unwrap_or(FLOOR_GREY)
    }

    fn draw_background(&self) -> Vec<f32> {
        let (w, h) = (self.camera.lens.width_px, self.camera.lens.height_px);
        let mut image = vec![FLOOR_GREY; (w * h) as usize];
        for m in &self.floor_markers {
            let r = m.size
                * (0.5 + FLOOR_PAD_CELLS / f64::from(TAG36H11_CELLS))
                * std::f64::consts::SQRT_2;
            let Some([u0, v0, u1, v1]) = self.pixel_box([m.centre[0], m.centre[1], 0.0], r) else {
                continue;
            };
            let n = self.settings.supersampling;
            for v in v0..v1 {
                for u in u0..u1 {
                    let mut sum = 0.0f64;
                    for sy in 0..n {
                        for sx in 0..n {
                            let fx = (f64::from(sx) + 0.5) / f64::from(n);
                            let fy = (f64::from(sy) + 0.5) / f64::from(n);
                            sum += f64::from(self.shade_floor(self.ray(u, v, fx, fy)));
                        }
                    }
                    image[(v * w + u) as usize] = (sum / f64::from(n * n)) as f32;
                }
            }
        }
        image
    }

    /// Separable Gaussian blur of the whole image in place.
    fn blur(&mut self, image: &mut [f32]) {
        if self.settings.blur_sigma_px <= 0.0 {
            return;
        }
        let radius = self.blur_radius as isize;
        let kernel = &self.kernel;
        let w = self.camera.lens.width_px as isize;
        let h = self.camera.lens.height_px as isize;
        self.scratch.resize(image.len(), 0.0);
        let tmp = &mut self.scratch;
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for (k, kv) in kernel.iter().enumerate() {
                    let xx = (x + k as isize - radius).clamp(0, w - 1);
                    acc += kv * image[(y * w + xx) as usize];
                }
                tmp[(y * w + x) as usize] = acc;
            }
        }
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for (k, kv) in kernel.iter().enumerate() {
                    let yy = (y + k as isize - radius).clamp(0, h - 1);
                    acc += kv * tmp[(yy * w + x) as usize];
                }
                image[(y * w + x) as usize] = acc;
            }
        }
    }
}

/// The normalised Gaussian kernel of the optical blur and its reach, px: taps to three sigma,
/// or the single tap 1 without blur.
fn blur_kernel(sigma: f64) -> (Vec<f32>, usize) {
    if sigma <= 0.0 {
        return (vec![1.0], 0);
    }
    let radius = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f32> = (-radius..=radius)
        .map(|k| (-(k * k) as f64 / (2.0 * sigma * sigma)).exp())
        .map(|x| x as f32)
        .collect();
    let total: f32 = kernel.iter().sum();
    (
        kernel.iter().map(|k| k / total).collect(),
        radius.unsigned_abs(),
    )
}

/// `x.floor()` for the bounded coordinates here (|x| < 2^52, or NaN, which gives NaN), without
/// the library call `f64::floor` costs on CPUs without SSE4.1.
fn floor(x: f64) -> f64 {
    if x.is_nan() || x.abs() >= 4.0e15 {
        return x.floor();
    }
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

/// A grey level to the sensor's 8 bits.
fn quantise(g: f32) -> u8 {
    g.round().clamp(0.0, 255.0) as u8
}

/// Quantise a whole image with the frame's noise (see `NoiseDraw`) into `out`.
fn quantise_frame(src: &[f32], field: &[f32], noise: NoiseDraw, out: &mut Vec<u8>) {
    if field.len() != src.len() || noise.scale == 0.0 {
        out.extend(src.iter().map(|&g| quantise(g)));
        return;
    }
    let (head, tail) = src.split_at(src.len() - noise.offset);
    let (wrapped, from_offset) = field.split_at(noise.offset);
    let s = noise.scale;
    out.extend(
        head.iter()
            .zip(from_offset)
            .chain(tail.iter().zip(wrapped))
            .map(|(&g, &n)| quantise(g + s * n)),
    );
}

#[cfg(test)]
mod tests {
    use super::floor;

    #[test]
    fn fast_floor_is_floor() {
        let xs = [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            7.999_999_999,
            -7.999_999_999,
            8.0,
            -8.0,
            1e15,
            -1e15,
            3.9e15 + 0.5,
            1e300,
            -1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
        ];
        for x in xs {
            // `==`: -0.0 may come back as 0.0, which indexes and compares alike.
            assert!(floor(x) == x.floor(), "{x}");
        }
        assert!(floor(f64::NAN).is_nan());
        let mut v = -50.0;
        while v < 50.0 {
            assert_eq!(floor(v), v.floor(), "{v}");
            v += 0.013_7;
        }
    }
}
