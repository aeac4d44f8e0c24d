#include "mx_staf_lib.glsl"

void mx_staf_color3(vec3 A, vec3 D, vec3 R, vec3 O, float time, sampler2D phi, int phi_samples,
                    vec3 j_min, vec3 j_max, int phi_filtertype, int phi_uaddressmode,
                    out vec3 result)
{
    vec3 tp = R * time - O;
    vec3 curve = vec3(mx_staf_curve(phi, tp.x, j_min.x, j_max.x, phi_filtertype).r,
                      mx_staf_curve(phi, tp.y, j_min.y, j_max.y, phi_filtertype).g,
                      mx_staf_curve(phi, tp.z, j_min.z, j_max.z, phi_filtertype).b);
    result = A * curve + D;
}
