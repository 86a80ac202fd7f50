// endotwin camera renderer, deferred in two passes (see mod.rs for the method and its limits):
// a geometry pass with per-vertex equidistant-fisheye projection that finds each pixel's exact
// ray distance and shading normal, then a shading pass that lights each pixel once.
//
// Camera frame: OpenCV (x right, y down, z forward). Pixel (u, v): origin top-left.

struct Uniforms {
    cam_from_world: mat4x4<f32>,
    world_from_cam: mat4x4<f32>,
    lens: vec4<f32>,      // fx, fy, cx, cy (pixels)
    dist: vec4<f32>,      // k1..k4
    image: vec4<f32>,     // width, height, theta_clip (rad), far (m)
    light_a: vec4<f32>,   // count, I0, specular weight, shininess
    light_b: vec4<f32>,   // vignetting, noise std (0..1 units), rho_corner (px), 0
    material: vec4<f32>,  // kind (0 silicone, 1 mucosa), frequency (1/m), 0, 0
    albedo: vec4<f32>,    // linear RGB
    noise_seed: vec4<u32>,
    lights: array<vec4<f32>, 8>, // positions, camera frame (m)
};

@group(0) @binding(0) var<uniform> u: Uniforms;

// The geometry pass's outputs, read by the shading pass.
@group(1) @binding(0) var g_depth: texture_2d<u32>;
@group(1) @binding(1) var g_normal: texture_2d<u32>; // bits of the f32 components

struct VsIn {
    @location(0) pos: vec3<f32>,
    @location(1) nrm: vec3<f32>,
};

struct VsOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) p_cam: vec3<f32>,
    @location(1) n_cam: vec3<f32>,
};

@vertex
fn vs_main(v: VsIn) -> VsOut {
    var out: VsOut;
    let p = (u.cam_from_world * vec4<f32>(v.pos, 1.0)).xyz;
    let r = length(p.xy);
    let theta = atan2(r, p.z);
    let t2 = theta * theta;
    let k = u.dist;
    let theta_d = theta * (1.0 + t2 * (k.x + t2 * (k.y + t2 * (k.z + t2 * k.w))));
    let s = select(0.0, theta_d / r, r > 0.0);
    let px = u.lens.x * s * p.x + u.lens.z;
    let py = u.lens.y * s * p.y + u.lens.w;
    let ndc = vec2<f32>(2.0 * px / u.image.x - 1.0, 1.0 - 2.0 * py / u.image.y);
    // Depth-buffer value: ray distance / far (interpolated linearly: used only for
    // visibility; the exact distance is computed per fragment). Vertices beyond the clip
    // angle go past the far plane so no triangle wraps round the back of the lens.
    var z = length(p) / u.image.w;
    if (theta > u.image.z) {
        z = 2.0;
    }
    out.clip = vec4<f32>(ndc, z, 1.0);
    out.p_cam = p;
    out.n_cam = (u.cam_from_world * vec4<f32>(v.nrm, 0.0)).xyz;
    return out;
}

// The unit ray through pixel coordinates (u, v) (inverse of the fisheye, Newton on theta).
fn pixel_ray(uv: vec2<f32>) -> vec3<f32> {
    let mx = (uv.x - u.lens.z) / u.lens.x;
    let my = (uv.y - u.lens.w) / u.lens.y;
    let theta_d = sqrt(mx * mx + my * my);
    if (theta_d <= 0.0) {
        return vec3<f32>(0.0, 0.0, 1.0);
    }
    let k = u.dist;
    var theta = theta_d;
    // Newton iterations only for a distorted lens (a uniform branch).
    let iters = select(6, 0, all(k == vec4<f32>(0.0)));
    for (var i = 0; i < iters; i++) {
        let t2 = theta * theta;
        let f = theta * (1.0 + t2 * (k.x + t2 * (k.y + t2 * (k.z + t2 * k.w)))) - theta_d;
        let df = 1.0 + t2 * (3.0 * k.x + t2 * (5.0 * k.y + t2 * (7.0 * k.z + t2 * 9.0 * k.w)));
        theta = theta - f / df;
    }
    let sn = sin(theta) / theta_d;
    return vec3<f32>(mx * sn, my * sn, cos(theta));
}

// PCG-style 3D integer hash (Jarzynski & Olano 2020).
fn pcg3d(v_in: vec3<u32>) -> vec3<u32> {
    var v = v_in * 1664525u + 1013904223u;
    v.x += v.y * v.z;
    v.y += v.z * v.x;
    v.z += v.x * v.y;
    v = v ^ (v >> vec3<u32>(16u));
    v.x += v.y * v.z;
    v.y += v.z * v.x;
    v.z += v.x * v.y;
    return v;
}

fn hash1(c: vec3<i32>) -> f32 {
    return f32(pcg3d(bitcast<vec3<u32>>(c)).x >> 8u) * (1.0 / 16777216.0);
}

// Trilinear value noise in [0, 1).
fn vnoise(p: vec3<f32>) -> f32 {
    let i = vec3<i32>(floor(p));
    let f = fract(p);
    let w = f * f * (3.0 - 2.0 * f);
    let a = mix(hash1(i), hash1(i + vec3<i32>(1, 0, 0)), w.x);
    let b = mix(hash1(i + vec3<i32>(0, 1, 0)), hash1(i + vec3<i32>(1, 1, 0)), w.x);
    let c = mix(hash1(i + vec3<i32>(0, 0, 1)), hash1(i + vec3<i32>(1, 0, 1)), w.x);
    let d = mix(hash1(i + vec3<i32>(0, 1, 1)), hash1(i + vec3<i32>(1, 1, 1)), w.x);
    return mix(mix(a, b, w.y), mix(c, d, w.y), w.z);
}

// Mucosa: mottled reddish base, dark fold creases, two scales of vessels.
fn mucosa_albedo(pw: vec3<f32>) -> vec3<f32> {
    let q = pw * u.material.y; // ~4 mm per unit at 250 / m
    let mottle = vnoise(q * 0.35 + vec3<f32>(7.1, 3.3, 1.7));
    var col = u.albedo.xyz * (0.85 + 0.3 * mottle);
    // Folds: creases along a low-frequency ridge pattern.
    let fold = abs(vnoise(q * 0.12 + vec3<f32>(11.0, 5.0, 2.0)) - 0.5);
    col = col * (0.75 + 0.25 * smoothstep(0.0, 0.08, fold));
    // Vessels: thin lines on the 0.5 level set of band-limited noise.
    let n1 = vnoise(q) * 0.65 + vnoise(q * 2.1 + vec3<f32>(3.0, 9.0, 4.0)) * 0.35;
    let big = 1.0 - smoothstep(0.0, 0.03, abs(n1 - 0.5));
    let n2 = vnoise(q * 3.3 + vec3<f32>(17.0, 1.0, 8.0));
    let small = 1.0 - smoothstep(0.0, 0.04, abs(n2 - 0.5));
    let vessel = vec3<f32>(0.45, 0.08, 0.12);
    col = mix(col, vessel, 0.75 * big);
    col = mix(col, vessel * 1.3, 0.35 * small);
    return col;
}

// Geometry pass: the ray distance (bits of the f32, R32Uint target) and the unit shading
// normal facing the viewer (camera frame).
struct GeomOut {
    @location(0) depth: u32,
    @location(1) normal: vec4<u32>, // bits of the f32 components (Rgba32Uint target)
};

@fragment
fn fs_geometry(in: VsOut) -> GeomOut {
    let P = in.p_cam;
    // The interpolated point lies on the triangle's plane: its screen derivatives span it.
    let g = cross(dpdxFine(P), dpdyFine(P));
    let d = pixel_ray(in.clip.xy);
    let gn = length(g);
    var t = length(P);
    var ng = vec3<f32>(0.0, 0.0, -1.0);
    if (gn > 0.0) {
        ng = g / gn;
        let den = dot(d, ng);
        if (abs(den) > 1e-7) {
            let tp = dot(P, ng) / den;
            if (tp > 0.0) {
                t = tp;
            }
        }
    } else {
        ng = -normalize(P);
    }
    let X = t * d;
    // A fragment whose ray meets its plane far from the rasterised point belongs to a
    // triangle whose straight-edged image does not cover this ray (wrap-around): drop it.
    if (distance(X, P) > 0.25 * length(P) + 1e-4) {
        discard;
    }
    // Orient the normals towards the viewer.
    if (dot(ng, X) > 0.0) {
        ng = -ng;
    }
    var n = in.n_cam;
    let nl = length(n);
    n = select(ng, n / nl, nl > 0.0);
    if (dot(n, ng) < 0.0) {
        n = -n;
    }
    var out: GeomOut;
    out.depth = bitcast<u32>(t);
    out.normal = vec4<u32>(bitcast<vec3<u32>>(n), 0u);
    return out;
}

// Shading pass: one triangle covering the image.
@vertex
fn vs_fullscreen(@builtin(vertex_index) i: u32) -> @builtin(position) vec4<f32> {
    let xy = vec2<f32>(f32((i << 1u) & 2u), f32(i & 2u));
    return vec4<f32>(2.0 * xy - 1.0, 0.0, 1.0);
}

@fragment
fn fs_shade(@builtin(position) frag: vec4<f32>) -> @location(0) vec4<f32> {
    let pix = vec2<u32>(frag.xy);
    let t_bits = textureLoad(g_depth, pix, 0).x;
    if (t_bits == 0u) {
        return vec4<f32>(0.0, 0.0, 0.0, 1.0); // no surface
    }
    let t = bitcast<f32>(t_bits);
    let n = bitcast<vec3<f32>>(textureLoad(g_normal, pix, 0).xyz);
    let d = pixel_ray(frag.xy);
    let X = t * d;
    var albedo = u.albedo.xyz;
    if (u.material.x > 0.5) {
        albedo = mucosa_albedo((u.world_from_cam * vec4<f32>(X, 1.0)).xyz);
    }
    let V = -d;
    var diffuse = 0.0;
    var spec = 0.0;
    let count = i32(u.light_a.x);
    for (var i = 0; i < count; i++) {
        let L = u.lights[i].xyz - X;
        let d2 = max(dot(L, L), 1e-10);
        let l = L * inverseSqrt(d2);
        // Wide-angle light guide: ((1 + cos phi) / 2), phi from the camera's +z axis.
        let emit = 0.5 * (1.0 - l.z);
        let e = u.light_a.y * emit / d2;
        let ndl = max(dot(n, l), 0.0);
        diffuse += e * ndl;
        let h = normalize(l + V);
        spec += e * ndl * pow(max(dot(n, h), 0.0), u.light_a.w);
    }
    var c = albedo * diffuse + vec3<f32>(u.light_a.z * spec);
    // Vignetting (radial, in the image).
    let rho = length(frag.xy - u.lens.zw) / u.light_b.z;
    c = c * max(1.0 - u.light_b.x * rho * rho, 0.0);
    // Display gamma.
    c = pow(clamp(c, vec3<f32>(0.0), vec3<f32>(1.0)), vec3<f32>(1.0 / 2.2));
    // Seeded sensor noise: Gaussian per channel from a per-pixel hash of the frame's seed.
    if (u.light_b.y > 0.0) {
        let h1 = pcg3d(vec3<u32>(pix.x, pix.y, u.noise_seed.x));
        let h2 = pcg3d(vec3<u32>(pix.x ^ u.noise_seed.y, pix.y, h1.z));
        let u1 = (f32(h1.x >> 8u) + 1.0) * (1.0 / 16777216.0);
        let u2 = f32(h1.y >> 8u) * (1.0 / 16777216.0);
        let u3 = (f32(h2.x >> 8u) + 1.0) * (1.0 / 16777216.0);
        let u4 = f32(h2.y >> 8u) * (1.0 / 16777216.0);
        let r1 = sqrt(-2.0 * log(u1));
        let r2 = sqrt(-2.0 * log(u3));
        let gz = vec3<f32>(r1 * cos(6.2831853 * u2), r1 * sin(6.2831853 * u2), r2 * cos(6.2831853 * u4));
        c = clamp(c + u.light_b.y * gz, vec3<f32>(0.0), vec3<f32>(1.0));
    }
    return vec4<f32>(c, 1.0);
}
