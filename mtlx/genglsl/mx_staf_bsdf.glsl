#include "libraries/pbrlib/genglsl/lib/mx_closure_type.glsl"
#include "libraries/pbrlib/genglsl/lib/mx_microfacet_specular.glsl"
#include "mx_staf_ggx.glsl"

// The direction towards the viewer. MaterialX's surface node gives V = normalize(eye - P),
// which Storm computes from the camera's position also for an orthographic camera, where
// every pixel looks along the camera's axis (5 units from a 2-unit board, the lobe moved
// by up to 12%). Storm's shaders know the projection (HD_SHADER_API is Storm's): an
// orthographic camera's view vector is its +z axis in world space. Other hosts (MaterialX's
// GLSL renderer, the browser's ESSL) keep V.
vec3 mx_staf_view(vec3 V)
{
#if defined(HD_SHADER_API)
    mat4 projection = mat4(GetProjectionMatrix());
    if (abs(projection[3][3] - 1.0) < 1e-5)
    {
        return normalize(vec3(mat4(GetWorldToViewInverseMatrix())[2]));
    }
#endif
    return V;
}

// The paper's BRDF (Eq. 1), white-standard units, as pipeline/core/brdf.py defines it:
//   f = (Kd + Ks exp(-(theta_h / sigma)^2) / (4 cos_i cos_o)) / pi
// Direct light is exact. Indirect light (dome lights) has no closed form for the Gaussian
// lobe: the environment prefiltered for the GGX roughness fitted to sigma, rescaled from
// GGX's directional albedo to the Gaussian lobe's, Ks sigma^2 (1 - 0.8 sigma^2) (its
// integral: within 1% for sigma <= 0.1, 3% at 0.6, away from grazing).
void mx_staf_bsdf(ClosureData closureData, float weight, vec3 Kd, float Ks, float sigma, vec3 N,
                  inout BSDF bsdf)
{
    bsdf.throughput = vec3(0.0);
    if (weight < M_FLOAT_EPS)
    {
        return;
    }
    vec3 V = mx_staf_view(closureData.V);
    N = mx_forward_facing_normal(N, V);
    float NdotV = clamp(dot(N, V), 1e-6, 1.0);
    float s = max(sigma, 1e-4);

    if (closureData.closureType == CLOSURE_TYPE_REFLECTION)
    {
        vec3 L = closureData.L;
        float NdotL = dot(N, L);
        if (NdotL <= 0.0)
        {
            bsdf.response = vec3(0.0);
            return;
        }
        vec3 H = normalize(L + V);
        float c = dot(N, H);
        float theta_h = atan(length(H - c * N), c);
        float lobe = Ks * exp(-(theta_h / s) * (theta_h / s)) / (4.0 * max(NdotL, 1e-6) * NdotV);
        bsdf.response = (Kd + vec3(lobe)) * NdotL * M_PI_INV * closureData.occlusion * weight;
    }
    else if (closureData.closureType == CLOSURE_TYPE_INDIRECT)
    {
        vec3 X = abs(N.z) < 0.999 ? normalize(cross(N, vec3(0.0, 0.0, 1.0))) : vec3(1.0, 0.0, 0.0);
        float alpha = clamp(mx_staf_ggx_alpha(s), M_FLOAT_EPS, 1.0);
        FresnelData fd = mx_init_fresnel_schlick(vec3(1.0), vec3(1.0), vec3(1.0), 5.0, 0.0, 1.5);
        vec3 radiance = mx_environment_radiance(N, V, X, vec2(alpha), 0, fd);
        float ggx_albedo = max(mx_ggx_dir_albedo(NdotV, alpha, 1.0, 1.0), 1e-4);
        float albedo = Ks * s * s * clamp(1.0 - 0.8 * s * s, 0.1, 1.0);
        bsdf.response = (Kd * mx_environment_irradiance(N) + radiance * (albedo / ggx_albedo))
                        * weight;
    }
}
