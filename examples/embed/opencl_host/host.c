/* A plain C host of generated OpenCL: builds the kernels file, runs scene_kernel_soa over points.
 *
 *   sdfc compile FILE.sdf --target opencl --prefix scene -o scene.cl
 *   sdfc compile FILE.sdf --target c --prefix scene -o scene.h     (for scene_defaults())
 *   cc -std=c99 -O2 -I. host.c -o host -lOpenCL -lm
 *   ./host scene.cl POINTS.f32 VALUES.f32       (float32 x, y, z rows in; float32 values out)
 *
 * The params struct of the C header has the OpenCL struct's bytes (spec/abi.md, "OpenCL hosts"),
 * so scene_defaults() is what the kernel gets by value. The kernel returns where i >= n: the
 * global size is rounded up to a multiple of 64 (the work-group size is the driver's choice).
 */
#define CL_TARGET_OPENCL_VERSION 120
#include <CL/cl.h>
#include <stdio.h>
#include <stdlib.h>

#include "scene.h"

#define CHECK(call)                                                              \
    do {                                                                         \
        cl_int err_ = (call);                                                    \
        if (err_ != CL_SUCCESS) {                                                \
            fprintf(stderr, "host: %s failed: OpenCL error %d\n", #call, err_);  \
            return 1;                                                            \
        }                                                                        \
    } while (0)

static char *read_file(const char *path, size_t *size) {
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *buf = malloc((size_t)n + 1);
    if (buf && fread(buf, 1, (size_t)n, f) != (size_t)n) {
        free(buf);
        buf = NULL;
    }
    fclose(f);
    if (buf) buf[n] = '\0';
    *size = (size_t)n;
    return buf;
}

int main(int argc, char **argv) {
    if (argc != 4) {
        fprintf(stderr, "usage: host KERNELS.cl POINTS.f32 VALUES.f32\n");
        return 2;
    }
    size_t src_size, pts_size;
    char *src = read_file(argv[1], &src_size);
    float *pts = (float *)read_file(argv[2], &pts_size);
    if (!src || !pts) {
        fprintf(stderr, "host: cannot read %s or %s\n", argv[1], argv[2]);
        return 1;
    }
    cl_uint n = (cl_uint)(pts_size / (3 * sizeof(float)));
    if (n == 0) {
        fprintf(stderr, "host: %s holds no points\n", argv[2]);
        return 1;
    }
    float *xyz = malloc(3 * (size_t)n * sizeof(float)), *values = malloc((size_t)n * sizeof(float));
    for (cl_uint i = 0; i < n; ++i) {
        xyz[i] = pts[3 * i];
        xyz[n + i] = pts[3 * i + 1];
        xyz[2 * n + i] = pts[3 * i + 2];
    }

    cl_platform_id platform;
    cl_device_id device;
    cl_int err;
    CHECK(clGetPlatformIDs(1, &platform, NULL));
    CHECK(clGetDeviceIDs(platform, CL_DEVICE_TYPE_ALL, 1, &device, NULL));
    cl_context ctx = clCreateContext(NULL, 1, &device, NULL, NULL, &err);
    CHECK(err);
    cl_command_queue queue = clCreateCommandQueue(ctx, device, 0, &err);
    CHECK(err);
    const char *sources[] = {src};
    cl_program program = clCreateProgramWithSource(ctx, 1, sources, &src_size, &err);
    CHECK(err);
    if (clBuildProgram(program, 1, &device, "", NULL, NULL) != CL_SUCCESS) {  /* no math options: exact */
        char log[16384];
        clGetProgramBuildInfo(program, device, CL_PROGRAM_BUILD_LOG, sizeof log, log, NULL);
        fprintf(stderr, "host: the kernels do not build:\n%s\n", log);
        return 1;
    }
    cl_kernel kernel = clCreateKernel(program, "scene_kernel_soa", &err);
    CHECK(err);

    size_t bytes = (size_t)n * sizeof(float);
    cl_mem bx = clCreateBuffer(ctx, CL_MEM_READ_ONLY | CL_MEM_COPY_HOST_PTR, bytes, xyz, &err);
    CHECK(err);
    cl_mem by = clCreateBuffer(ctx, CL_MEM_READ_ONLY | CL_MEM_COPY_HOST_PTR, bytes, xyz + n, &err);
    CHECK(err);
    cl_mem bz = clCreateBuffer(ctx, CL_MEM_READ_ONLY | CL_MEM_COPY_HOST_PTR, bytes, xyz + 2 * n, &err);
    CHECK(err);
    cl_mem bv = clCreateBuffer(ctx, CL_MEM_WRITE_ONLY, bytes, NULL, &err);
    CHECK(err);
    scene_params params = scene_defaults();  /* the same bytes as the kernel's struct */
    CHECK(clSetKernelArg(kernel, 0, sizeof bx, &bx));
    CHECK(clSetKernelArg(kernel, 1, sizeof by, &by));
    CHECK(clSetKernelArg(kernel, 2, sizeof bz, &bz));
    CHECK(clSetKernelArg(kernel, 3, sizeof bv, &bv));
    CHECK(clSetKernelArg(kernel, 4, sizeof params, &params));
    CHECK(clSetKernelArg(kernel, 5, sizeof n, &n));
    size_t global = ((size_t)n + 63) / 64 * 64;  /* rounded up: the kernel skips i >= n */
    CHECK(clEnqueueNDRangeKernel(queue, kernel, 1, NULL, &global, NULL, 0, NULL, NULL));
    CHECK(clEnqueueReadBuffer(queue, bv, CL_TRUE, 0, (size_t)n * sizeof(float), values, 0, NULL, NULL));
    FILE *out = fopen(argv[3], "wb");
    if (!out || fwrite(values, sizeof(float), n, out) != n || fclose(out) != 0) {
        fprintf(stderr, "host: cannot write %s\n", argv[3]);
        return 1;
    }
    printf("%u values, bound %g\n", n, (double)scene_lipschitz(&params));
    return 0;
}
