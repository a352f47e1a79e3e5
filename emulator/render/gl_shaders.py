"""GLSL of the GL renderer: the scene, the water behind it and the marine snow.

All draw into the pinhole view (see `distortion`). The scene's fragment shader is built
per look and kind of surface from ``#define``s, so that a feature that is off costs
nothing (llvmpipe runs both sides of a branch): ``LIT`` (the lamps: Lambert, their cone
and distance falloff), ``WATER`` (attenuation toward the water colour over the distance)
and ``SEDIMENT`` (the seabed's grain). The backscatter veil, vignetting and noise are the
same per-pixel maps as the NumPy renderer's, applied after the lens. Colours are written
as BGR, so that a read-back is already OpenCV's channel order.
"""

from __future__ import annotations

from .gl_dirty import BANDS

VERSION = "#version 330\n"
MAX_PARTS = 160  # primitives per draw call: 5 vec4 each, within GL's 16 KiB uniform block

LAMP = """
uniform vec3 u_lamp_axis;    // camera frame, unit
uniform vec4 u_cone;         // cos inner, cos outer, light cone on (0/1), spill fraction

float lamp(vec3 dir) {
    if (u_cone.z < 0.5) return 1.0;
    float t = clamp((dot(dir, u_lamp_axis) - u_cone.y) / (u_cone.x - u_cone.y), 0.0, 1.0);
    return u_cone.w + (1.0 - u_cone.w) * t * t * (3.0 - 2.0 * t);
}
"""

SCENE_VERTEX = f"""
const int MAX_PARTS = {MAX_PARTS};
layout(std140) uniform Parts {{  // per primitive: 4 columns camera <- primitive, the colour
    vec4 u_parts[5 * MAX_PARTS];
}};
uniform mat4 u_projection;
in vec3 in_position;
in vec3 in_normal;
in int in_part;
out vec3 v_camera;
out vec3 v_normal;
out vec2 v_local;
flat out vec3 v_colour;
#ifdef VERTEX_LIGHT
out vec3 v_shaded;
#endif
void main() {{
    int k = 5 * in_part;
    mat4 model = mat4(u_parts[k], u_parts[k + 1], u_parts[k + 2], u_parts[k + 3]);
    vec4 p = model * vec4(in_position, 1.0);
    v_camera = p.xyz;
    v_normal = mat3(model) * in_normal;
    v_local = in_position.xy;
    v_colour = u_parts[k + 4].rgb;
#ifdef VERTEX_LIGHT
    v_shaded = shade(v_colour, v_camera, normalize(v_normal));
#endif
    gl_Position = u_projection * p;
}}
"""

SEDIMENT = """
uniform float u_sediment;    // strength of the seabed's grain

float hash(vec2 cell) {
    uvec2 q = uvec2(ivec2(cell) + 32768) * uvec2(1597334673u, 3812015801u);
    uint n = (q.x ^ q.y) * 1597334673u;
    return float(n >> 8) * (1.0 / 16777216.0);
}

float value_noise(vec2 p) {  // -0.5 .. 0.5, smooth
    vec2 i = floor(p);
    vec2 f = fract(p);
    vec2 s = f * f * (3.0 - 2.0 * f);
    float a = mix(hash(i), hash(i + vec2(1.0, 0.0)), s.x);
    float b = mix(hash(i + vec2(0.0, 1.0)), hash(i + vec2(1.0, 1.0)), s.x);
    return mix(a, b, s.y) - 0.5;
}

// Sand and silt, a function of the position on the seabed only (stable over time):
// patches (three octaves of value noise), ripples across a slowly bending crest line;
// each fades out where a pixel spans its wavelength, so the far seabed does not shimmer.
vec3 sediment(vec3 rgb, vec2 p, float pixel_m) {
    float grain = 0.0;
    float wavelength = 0.8;
    float amplitude = 0.6;
    for (int i = 0; i < 3; i++) {
        float fade = clamp(wavelength / (3.0 * pixel_m) - 1.0, 0.0, 1.0);
        grain += amplitude * fade * value_noise(p / wavelength + vec2(17.0 * float(i), 5.0));
        wavelength *= 0.3;
        amplitude *= 0.55;
    }
    float crest = dot(p, vec2(0.83, 0.55)) / 0.12 + 3.0 * value_noise(p * 0.7);
    float ripple = sin(6.2831853 * crest) * clamp(0.12 / (3.0 * pixel_m) - 1.0, 0.0, 1.0);
    float shade = 1.0 + u_sediment * (1.2 * grain + 0.15 * ripple);
    vec3 silt = vec3(0.85, 0.9, 0.95);  // darker patches turn a little grey
    return rgb * shade * mix(vec3(1.0), silt, u_sediment * clamp(-2.0 * grain, 0.0, 1.0));
}
"""

SHADE = """
uniform vec3 u_water;        // rgb 0..1
uniform vec3 u_beta_log2;    // -attenuation per channel x log2(e), 1/m
uniform vec2 u_light;        // ambient (1 = flat colour), 1 / lamp range^2 (1/m^2, 0: none)

vec3 shade(vec3 rgb, vec3 camera, vec3 normal) {  // camera frame, m; normal unit
#if defined(LIT) || defined(WATER)
    float d = length(camera);
#endif
#ifdef LIT
    vec3 view = camera / d;
    float lambert = abs(dot(normal, view));
    float range = 1.0 / (1.0 + d * d * u_light.y);
    rgb *= u_light.x + (1.0 - u_light.x) * lambert * lamp(view) * range;
#endif
#ifdef WATER
    vec3 transmit = exp2(u_beta_log2 * d);
    rgb = rgb * transmit + u_water * (1.0 - transmit);
#endif
    return rgb;
}
"""

SCENE_FRAGMENT = """
#ifdef TEXTURED
uniform sampler2D u_texture;  // grey, mipmapped: a printed plane (`texture`)
uniform vec2 u_texture_size;  // the plane's extent, m
#endif
in vec3 v_camera;
in vec3 v_normal;
in vec2 v_local;
flat in vec3 v_colour;
#ifdef VERTEX_LIGHT
in vec3 v_shaded;
#endif
out vec4 f_colour;
void main() {
#ifdef VERTEX_LIGHT
    f_colour = vec4(v_shaded.bgr, 1.0);
#else
    vec3 rgb = v_colour;
#ifdef TEXTURED
    rgb *= texture(u_texture, v_local / u_texture_size + 0.5).r;
#endif
#ifdef SEDIMENT
    rgb = sediment(rgb, v_local, length(fwidth(v_local)));
#endif
    f_colour = vec4(shade(rgb, v_camera, normalize(v_normal)).bgr, 1.0);
#endif
}
"""

BACKGROUND_VERTEX = """
in vec2 in_position;         // clip space, on the far plane
in vec3 in_colour;           // BGR 0..1
out vec3 v_colour;
void main() {
    v_colour = in_colour;
    gl_Position = vec4(in_position, 1.0, 1.0);
}
"""

BACKGROUND_FRAGMENT = """
in vec3 v_colour;
out vec4 f_colour;
void main() {
    f_colour = vec4(v_colour, 1.0);
}
"""

SNOW_VERTEX = (
    LAMP
    + """
uniform mat4 u_projection;
uniform vec4 u_snow;         // green attenuation 1/m, min radius px, max radius px, halo
uniform float u_focal;       // pinhole focal length, px
in vec3 in_position;         // camera frame, m
in vec2 in_particle;         // diameter m, brightness 0..1
out float v_radius;
out float v_size;
out float v_strength;
void main() {
    float d = length(in_position);
    v_radius = clamp(u_focal * in_particle.x / (2.0 * in_position.z), u_snow.y, u_snow.z);
    v_size = 4.0 * v_radius + 2.0;  // the halo's diameter and a pixel of antialiasing
    v_strength = in_particle.y * exp(-u_snow.x * d) * lamp(in_position / d);
    gl_PointSize = v_size;
    gl_Position = u_projection * vec4(in_position, 1.0);
}
"""
)

SNOW_FRAGMENT = """
uniform vec4 u_snow;
uniform vec3 u_snow_bgr;
in float v_radius;
in float v_size;
in float v_strength;
out vec4 f_colour;
void main() {
    float r = length(gl_PointCoord - 0.5) * v_size;
    float core = clamp(v_radius - r + 0.5, 0.0, 1.0);
    float halo = clamp(2.0 * v_radius - r + 0.5, 0.0, 1.0);
    float alpha = 1.0 - (1.0 - u_snow.w * v_strength * halo) * (1.0 - v_strength * core);
    if (alpha <= 0.0) discard;
    f_colour = vec4(u_snow_bgr, alpha);
}
"""


def scene_program(
    lit: bool, water: bool, sediment: bool, vertex_light: bool, textured: bool = False
) -> tuple[str, str]:
    """The scene's vertex and fragment shaders with only the features asked for.

    ``vertex_light``: light at the vertices and interpolate (objects: their meshes are
    fine enough), else per fragment (the seabed: one large quad, and its grain).
    ``textured``: a plane's colour times a grey texture over its extent (a printed board).
    """
    flags = (
        ("LIT", lit),
        ("WATER", water),
        ("SEDIMENT", sediment),
        ("VERTEX_LIGHT", vertex_light),
        ("TEXTURED", textured),
    )
    head = VERSION + "".join(f"#define {name}\n" for name, on in flags if on) + LAMP + SHADE
    vertex = head + SCENE_VERTEX
    fragment = head + (SEDIMENT if sediment else "") + SCENE_FRAGMENT
    return vertex, fragment


def source(body: str) -> str:
    """A complete shader source."""
    return VERSION + body


# The lens and the look, one full-screen pass at the camera's resolution: each pixel reads
# where its ray falls in the pinhole view (the precomputed distortion map), samples the
# supersampled view there bilinearly (which also averages the supersamples), then applies
# veil and vignetting and adds the sensor noise in 8-bit steps, as `underwater.finish`.
LENS_VERTEX = """
in vec2 in_position;
void main() {
    gl_Position = vec4(in_position, 0.0, 1.0);
}
"""

LENS_FRAGMENT = """
uniform sampler2D u_pinhole;     // the pinhole view, BGRA, bilinear, clamped at its edges
uniform sampler2D u_map;         // per pixel: where its ray falls in the pinhole view, px
uniform sampler2D u_look;        // per pixel: veil offset (bgr) and gain (a), 8-bit units / 255
uniform sampler2D u_noise;       // the noise bank, whole 8-bit units (bgr)
uniform vec2 u_pinhole_size;     // px
uniform ivec2 u_noise_offset;    // this frame's window of the bank
uniform int u_veil;              // veil and vignetting on (0/1)
uniform int u_noisy;             // noise on (0/1)
out vec4 f_colour;
void main() {
    ivec2 pixel = ivec2(gl_FragCoord.xy);
    vec2 at = texelFetch(u_map, pixel, 0).xy;
    vec3 c = texture(u_pinhole, (at + 0.5) / u_pinhole_size).rgb;
    if (u_veil != 0 || u_noisy != 0) {
        c = floor(c * 255.0 + 0.5);
        if (u_veil != 0) {
            vec4 veil = floor(texelFetch(u_look, pixel, 0) * 255.0 + 0.5);
            c = min(floor(c * veil.a / 255.0 + 0.5) + veil.rgb, 255.0);
        }
        if (u_noisy != 0) {
            c = clamp(c + texelFetch(u_noise, pixel + u_noise_offset, 0).rgb, 0.0, 255.0);
        }
        c /= 255.0;
    }
    f_colour = vec4(c, 1.0);
}
"""

# Which marine-snow particles nothing nearer hides: one point per particle, at pixel
# (its index, 0) of a one-row target, compares the particle's window depth with the
# scene's depth at the pinhole pixel of its centre (the depth buffer as a texture: the
# frame's where it was drawn anew, in its dirty bands, else the still layer's).
SNOW_PROBE_VERTEX = f"""
const int BANDS = {BANDS};
uniform mat4 u_projection;
uniform sampler2D u_depth;        // the frame's depth, in its bands
uniform sampler2D u_still_depth;  // the still layer's, elsewhere
uniform ivec2 u_bands[BANDS];  // per band of u_band_px rows: the columns x0:x1 drawn anew
uniform int u_band_px;
uniform vec2 u_size;         // the pinhole view, px
uniform float u_probes;      // width of the one-row target
in vec3 in_position;         // camera frame, m
out float v_unhidden;
void main() {{
    vec4 clip = u_projection * vec4(in_position, 1.0);
    vec3 ndc = clip.xyz / clip.w;
    ivec2 pixel = clamp(ivec2(floor((ndc.xy * 0.5 + 0.5) * u_size)), ivec2(0), ivec2(u_size) - 1);
    ivec2 span = u_bands[min(pixel.y / u_band_px, BANDS - 1)];
    bool drawn = pixel.x >= span.x && pixel.x < span.y;
    float scene = drawn ? texelFetch(u_depth, pixel, 0).r : texelFetch(u_still_depth, pixel, 0).r;
    v_unhidden = ndc.z * 0.5 + 0.5 < scene ? 1.0 : 0.0;
    gl_PointSize = 1.0;
    gl_Position = vec4((float(gl_VertexID) + 0.5) / u_probes * 2.0 - 1.0, 0.0, 0.0, 1.0);
}}
"""

SNOW_PROBE_FRAGMENT = """
in float v_unhidden;
out vec4 f_colour;
void main() {
    f_colour = vec4(v_unhidden, 0.0, 0.0, 1.0);
}
"""
