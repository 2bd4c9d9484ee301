// The page's sphere tracer, appended to the entry's generated GLSL ES 3.00 (which defines scene_sdf
// and the params uniform scene_u). It traces what `sdfc render` traces with its defaults: the fixed
// strategy (steps of f / L, L the server's bound at the page's params), inside the box, the box's
// cut face where a ray enters the solid, Lambertian light. Output 0 is the colour; output 1 holds
// (field evaluations, hit: 0 miss / 1 surface / 2 cut face, t, 1) for the overlays and the tests.
uniform float sdf_L;          // the Lipschitz bound; <= 0 (a constant field): steps of f
uniform vec2 sdf_size;        // the drawing buffer, pixels
uniform vec3 sdf_eye, sdf_fwd, sdf_right, sdf_up;
uniform float sdf_tan;        // tan(fov / 2), vertical
uniform vec3 sdf_box_lo, sdf_box_hi;
uniform float sdf_precision;  // a hit where |f / L| < precision * t
uniform int sdf_max_steps;
uniform bool sdf_cut;         // show the box's cut face
uniform int sdf_mode;         // 0 shaded, 1 the heat map of the evaluations
uniform float sdf_heat_top;   // evaluations shown as the heat map's top colour
uniform vec3 sdf_light, sdf_albedo, sdf_background;
uniform float sdf_ambient;
layout(location = 0) out vec4 sdf_color;
layout(location = 1) out vec4 sdf_stats;

vec3 sdf_srgb(vec3 linear) {
    vec3 x = clamp(linear, 0.0, 1.0);
    return mix(12.92 * x, 1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055, step(vec3(0.0031308), x));
}

// sdfc render --heatmap's colours (an inferno-like ramp), x in [0, 1]
vec3 sdf_heat(float x) {
    vec3 c[8] = vec3[8](vec3(0, 0, 4), vec3(40, 11, 84), vec3(101, 21, 110), vec3(159, 42, 99),
                        vec3(212, 72, 66), vec3(245, 125, 21), vec3(250, 193, 39), vec3(252, 255, 164));
    float s = clamp(x, 0.0, 1.0) * 7.0;
    int i = min(int(floor(s)), 6);
    return mix(c[i], c[i + 1], s - float(i)) / 255.0;
}

void main() {
    // pixel centres, the top row first as in sdfc render (gl_FragCoord counts rows from the bottom)
    float sx = (2.0 * gl_FragCoord.x / sdf_size.x - 1.0) * sdf_tan * sdf_size.x / sdf_size.y;
    float sy = (2.0 * gl_FragCoord.y / sdf_size.y - 1.0) * sdf_tan;
    vec3 rd = normalize(sdf_fwd + sx * sdf_right + sy * sdf_up), eye = sdf_eye;
    float inv_l = sdf_L > 0.0 ? 1.0 / sdf_L : 1.0;
    vec3 inv = 1.0 / rd, a = (sdf_box_lo - eye) * inv, b = (sdf_box_hi - eye) * inv;
    vec3 tlo = min(a, b), thi = max(a, b);
    float t0 = max(max(max(tlo.x, tlo.y), tlo.z), 0.0), t1 = min(min(thi.x, thi.y), thi.z);
    float h = 1e-3 * length(sdf_box_hi - sdf_box_lo);  // the normal's central differences
    int hit = 0, evals = 0, steps = 0;
    float t = t0, side = 1.0;
    vec3 n = vec3(0.0), q = eye + t * rd;
    // One loop and one call of scene_sdf: the march (phase 0), then the six samples of the normal
    // (phases 1-6). Each call site of the field is compiled separately (SwiftShader takes minutes
    // over a large field called at seven sites); the loop also ends where the ray leaves the box.
    int phase = t0 <= t1 ? 0 : 7;
    for (int i = 0; i < sdf_max_steps + 8 && phase < 7; ++i) {
        float f = scene_sdf(q);
        evals += phase == 0 ? 1 : 0;
        if (phase > 0) {
            int axis = (phase - 1) / 2;
            n[axis] += phase % 2 == 1 ? f : -f;
            phase += 1;
            vec3 e = vec3(0.0);
            if (phase < 7) e[(phase - 1) / 2] = phase % 2 == 1 ? h : -h;
            q = eye + t * rd + e;
            continue;
        }
        float d = f * inv_l;
        if (i == 0) {
            side = d < 0.0 ? -1.0 : 1.0;
            if (sdf_cut && d < 0.0 && t > 0.0) {
                hit = 2;
                phase = 7;
                break;
            }
        }
        if (isnan(d)) {
            phase = 7;
        } else if (steps >= sdf_max_steps) {
            // out of steps: a grazing ray that ended right at the surface is a hit
            hit = t <= t1 && abs(d) < 10.0 * sdf_precision * max(t, 1e-3) ? 1 : 0;
            phase = hit == 1 ? 1 : 7;
        } else if (abs(d) < sdf_precision * max(t, 1e-3)) {
            hit = 1;
            phase = 1;
        } else if (t > t1) {
            phase = 7;
        } else {
            steps += 1;
            t += side * d;
            q = eye + t * rd;
            continue;
        }
        q = eye + t * rd + vec3(h, 0.0, 0.0);
    }
    vec3 rgb = sdf_background;
    vec3 p = eye + t * rd;
    if (hit == 2) {
        vec3 e = min(abs(p - sdf_box_lo), abs(sdf_box_hi - p));
        vec3 sg = vec3(p.x - sdf_box_lo.x < sdf_box_hi.x - p.x ? -1.0 : 1.0,
                       p.y - sdf_box_lo.y < sdf_box_hi.y - p.y ? -1.0 : 1.0,
                       p.z - sdf_box_lo.z < sdf_box_hi.z - p.z ? -1.0 : 1.0);
        n = e.x <= e.y && e.x <= e.z ? vec3(sg.x, 0.0, 0.0) : (e.y <= e.z ? vec3(0.0, sg.y, 0.0) : vec3(0.0, 0.0, sg.z));
    } else if (hit == 1) {
        n = length(n) > 0.0 ? normalize(n) : n;
        n = dot(n, rd) > 0.0 ? -n : n;  // seen from inside
    }
    if (hit > 0) rgb = sdf_albedo * (sdf_ambient + (1.0 - sdf_ambient) * max(dot(n, normalize(sdf_light)), 0.0));
    sdf_color = sdf_mode == 1 ? vec4(sdf_heat(float(evals) / sdf_heat_top), 1.0) : vec4(sdf_srgb(rgb), 1.0);
    sdf_stats = vec4(float(evals), float(hit), t, 1.0);
}
