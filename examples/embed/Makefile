# Builds the embedding examples for one .sdf file (spec/abi.md): each host uses the generated code
# unchanged. `make` builds the C++ tracer and the OpenCL host; `make web` writes the WebGL2 page's
# shader, the Shadertoy paste and the WGSL module of webgpu/run.py. The tests set BUILD to a
# scratch folder.
SDF ?= ../dataset/gyroid_3d.sdf
SDFC ?= sdfc
BUILD ?= build
CXX ?= c++
CC ?= cc

all: $(BUILD)/tracer $(BUILD)/opencl_host
web: $(BUILD)/webgl2/index.html $(BUILD)/webgl2/scene.glsl $(BUILD)/shadertoy.glsl $(BUILD)/scene.wgsl

$(BUILD)/scene.h: $(SDF)
	@mkdir -p $(BUILD)
	$(SDFC) compile $(SDF) --target c --prefix scene -o $@

$(BUILD)/scene.cl: $(SDF)
	@mkdir -p $(BUILD)
	$(SDFC) compile $(SDF) --target opencl --prefix scene -o $@

$(BUILD)/tracer: cpp_tracer/tracer.cpp $(BUILD)/scene.h
	$(CXX) -std=c++17 -O2 -fopenmp -Wall -Wextra -I$(BUILD) -o $@ cpp_tracer/tracer.cpp -lm

$(BUILD)/opencl_host: opencl_host/host.c $(BUILD)/scene.h $(BUILD)/scene.cl
	$(CC) -std=c99 -O2 -Wall -Wextra -I$(BUILD) -o $@ opencl_host/host.c -lOpenCL -lm

$(BUILD)/webgl2/index.html: webgl2/index.html
	@mkdir -p $(BUILD)/webgl2
	cp webgl2/index.html $@

$(BUILD)/webgl2/scene.glsl: $(SDF)
	@mkdir -p $(BUILD)/webgl2
	$(SDFC) compile $(SDF) --target glsl --glsl-version 300es --prefix scene -o $@

$(BUILD)/shadertoy.glsl: $(SDF)
	@mkdir -p $(BUILD)
	$(SDFC) compile $(SDF) --target glsl --glsl-mode shadertoy -o $@

$(BUILD)/scene.wgsl: $(SDF)
	@mkdir -p $(BUILD)
	$(SDFC) compile $(SDF) --target wgsl --prefix scene -o $@

.PHONY: all web
