// A sphere tracer for Shadertoy: paste this whole file into an Image tab. It shows what
// `sdfc render` shows with its defaults: the fixed strategy (steps of $P_eval / L, which never
// cross the surface), inside the box, the box's cut face where a ray enters the solid, and
// Lambertian light. Edit the constants below; $P_orbit turns the eye with iTime.
const vec3 $P_eye = $EYE;
const vec3 $P_target = $TARGET;
const vec3 $P_up = $UP;
const float $P_fov = $FOV;  // vertical, degrees
const float $P_orbit = 0.0;  // radians per second about the up axis through the target
const vec3 $P_box_lo = $BOX_LO;
const vec3 $P_box_hi = $BOX_HI;
const float $P_precision = $PRECISION;  // a hit where |f / L| < precision * t
const int $P_max_steps = $MAX_STEPS;
const vec3 $P_light = $LIGHT;  // toward the light (normalized below)
const float $P_ambient = $AMBIENT;
const vec3 $P_albedo = $ALBEDO;
const vec3 $P_background = $BACKGROUND;
// The Lipschitz bound of $P_eval at $P_u, computed by sdfc. After editing $P_u, define
// $P_BOUND_AT_RUNTIME: each pixel then calls $P_lipschitz($P_u) (a larger shader to compile).
const float $P_L = $BOUND;

// The ray's span inside the box: (t_enter, t_exit), empty when t_enter > t_exit.
vec2 $P_box_span(vec3 ro, vec3 rd) {
    vec3 inv = 1.0 / rd;
    vec3 a = ($P_box_lo - ro) * inv, b = ($P_box_hi - ro) * inv;
    vec3 lo = min(a, b), hi = max(a, b);
    return vec2(max(max(lo.x, lo.y), lo.z), min(min(hi.x, hi.y), hi.z));
}

vec3 $P_normal(vec3 p, float h) {
    vec3 dx = vec3(h, 0.0, 0.0), dy = vec3(0.0, h, 0.0), dz = vec3(0.0, 0.0, h);
    vec3 n = vec3($P_sdf(p + dx) - $P_sdf(p - dx), $P_sdf(p + dy) - $P_sdf(p - dy), $P_sdf(p + dz) - $P_sdf(p - dz));
    float len = length(n);
    return len > 0.0 ? n / len : vec3(0.0);
}

vec3 $P_srgb(vec3 linear) {
    vec3 x = clamp(linear, 0.0, 1.0);
    return mix(12.92 * x, 1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055, step(vec3(0.0031308), x));
}

void mainImage(out vec4 fragColor, in vec2 fragCoord) {
    float a = $P_orbit * iTime;
    vec3 k = normalize($P_up), v = $P_eye - $P_target;
    vec3 eye = $P_target + v * cos(a) + cross(k, v) * sin(a) + k * dot(k, v) * (1.0 - cos(a));
    vec3 fwd = normalize($P_target - eye);
    vec3 right = normalize(cross(fwd, k));
    vec3 up = cross(right, fwd);
    float th = tan(radians($P_fov) * 0.5);
    vec2 s = (2.0 * fragCoord / iResolution.xy - 1.0) * vec2(th * iResolution.x / iResolution.y, th);
    vec3 rd = normalize(fwd + s.x * right + s.y * up);
#ifdef $P_BOUND_AT_RUNTIME
    float L = $P_lipschitz($P_u);
#else
    float L = $P_L;
#endif
    float inv_l = L > 0.0 ? 1.0 / L : 1.0;
    vec2 span = $P_box_span(eye, rd);
    span.x = max(span.x, 0.0);
    int hit = 0;  // 0 miss, 1 surface, 2 the box's cut face
    float t = span.x;
    vec3 n = vec3(0.0);
    if (span.x <= span.y) {
        float d = $P_sdf(eye + t * rd) * inv_l;
        float side = d < 0.0 ? -1.0 : 1.0;
        if (d < 0.0 && t > 0.0) {
            hit = 2;
            vec3 p = eye + t * rd;
            vec3 e = min(abs(p - $P_box_lo), abs($P_box_hi - p));
            vec3 sg = vec3(p.x - $P_box_lo.x < $P_box_hi.x - p.x ? -1.0 : 1.0, p.y - $P_box_lo.y < $P_box_hi.y - p.y ? -1.0 : 1.0,
                           p.z - $P_box_lo.z < $P_box_hi.z - p.z ? -1.0 : 1.0);
            n = e.x <= e.y && e.x <= e.z ? vec3(sg.x, 0.0, 0.0) : (e.y <= e.z ? vec3(0.0, sg.y, 0.0) : vec3(0.0, 0.0, sg.z));
        }
        int steps = 0;
        for (int i = 0; i < $P_max_steps && hit == 0; ++i) {
            if (abs(d) < $P_precision * max(t, 1e-3) || isnan(d)) {
                hit = isnan(d) ? 0 : 1;
                break;
            }
            if (t > span.y) {
                break;
            }
            steps += 1;
            t += side * d;
            d = $P_sdf(eye + t * rd) * inv_l;
        }
        if (hit == 0 && steps >= $P_max_steps && abs(d) < 10.0 * $P_precision * max(t, 1e-3) && t <= span.y) {
            hit = 1;  // a grazing ray that ran out of steps right at the surface
        }
    }
    vec3 rgb = $P_background;
    if (hit > 0) {
        vec3 p = eye + t * rd;
        if (hit == 1) {
            n = $P_normal(p, 1e-3 * length($P_box_hi - $P_box_lo));
            n = dot(n, rd) > 0.0 ? -n : n;  // seen from inside
        }
        float lit = max(dot(n, normalize($P_light)), 0.0);
        rgb = $P_albedo * ($P_ambient + (1.0 - $P_ambient) * lit);
    }
    fragColor = vec4($P_srgb(rgb), 1.0);
}
