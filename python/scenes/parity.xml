<!-- The parity scene (mitsuba_scenes.parity) as a Mitsuba scene file, lit by nenv_envmap:
     Spot x1.6 standing on y = 0 (spot.obj's lowest vertex is at y = -0.730229), a 40 x 40 floor,
     potsdamer_platz_1k. Load it with nenv.mitsuba.load_file("python/scenes/parity.xml") after
     nenv.mitsuba.register(); change the emitter with -D style parameters, e.g.
     load_file(path, sampler="alias", compensation="false", spp=16, res=64). -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="res" value="256"/>
    <default name="sampler" value="alias"/>
    <default name="compensation" value="true"/>

    <integrator type="path">
        <integer name="max_depth" value="8"/>
        <integer name="rr_depth" value="5"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="40"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0, 2.2, 6.5" target="0, 0.8, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <emitter type="nenv_envmap">
        <string name="filename" value="../../assets/envmaps/potsdamer_platz_1k.hdr"/>
        <string name="sampler" value="$sampler"/>
        <boolean name="compensation" value="$compensation"/>
    </emitter>

    <shape type="obj">
        <string name="filename" value="../../assets/meshes/spot.obj"/>
        <transform name="to_world">
            <translate y="0.730229"/>
            <scale value="1.6"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.8, 0.8, 0.8"/>
        </bsdf>
    </shape>

    <shape type="rectangle">
        <transform name="to_world">
            <rotate x="1" angle="-90"/>
            <scale value="20"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.5, 0.5, 0.5"/>
        </bsdf>
    </shape>
</scene>
