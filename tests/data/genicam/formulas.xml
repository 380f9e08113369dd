<?xml version="1.0" encoding="utf-8"?>
<!-- A GenICam file written for vsd's tests: features that exist only as formulas over
     registers, as real cameras build them. Register map (all big-endian unless said):
     0x100 width, 0x104 height, 0x108 pixel format code, 0x10C binning, 0x110 exposure in
     ticks of 20 us after a 15 us offset, 0x118 timestamp (8 bytes), 0x120 gain as a
     little-endian float, 0x200 pointer to the user block (whose first word is a user id). -->
<RegisterDescription ModelName="vsdFormulaTest" VendorName="vsd" ToolTip="formulas"
    StandardNameSpace="GEV" SchemaMajorVersion="1" SchemaMinorVersion="1" SchemaSubMinorVersion="0"
    MajorVersion="1" MinorVersion="0" SubMinorVersion="0"
    ProductGuid="2b3c4d5e-6f70-4a81-92a3-b4c5d6e7f809" VersionGuid="3c4d5e6f-7081-4b92-a3b4-c5d6e7f8091a"
    xmlns="http://www.genicam.org/GenApi/Version_1_1">

  <Category Name="Root" NameSpace="Standard">
    <pFeature>Width</pFeature>
    <pFeature>Height</pFeature>
    <pFeature>PixelFormat</pFeature>
    <pFeature>BinningHorizontal</pFeature>
    <pFeature>BinnedWidth</pFeature>
    <pFeature>PayloadSize</pFeature>
    <pFeature>ExposureTime</pFeature>
    <pFeature>AcquisitionFrameRateMax</pFeature>
    <pFeature>Gain</pFeature>
    <pFeature>Timestamp</pFeature>
    <pFeature>UserID</pFeature>
  </Category>

  <!-- pValue indirection: Width → WidthValue → WidthReg; its maximum a formula of the
       binning (a binned sensor is narrower) -->
  <Integer Name="Width" NameSpace="Standard">
    <pValue>WidthValue</pValue>
    <Min>16</Min>
    <pMax>WidthMax</pMax>
    <Inc>16</Inc>
  </Integer>
  <Integer Name="WidthValue" NameSpace="Custom">
    <pValue>WidthReg</pValue>
  </Integer>
  <IntReg Name="WidthReg" NameSpace="Custom">
    <Address>0x100</Address>
    <Length>4</Length>
    <AccessMode>RW</AccessMode>
    <pPort>Device</pPort>
    <Cachable>NoCache</Cachable>
    <Sign>Unsigned</Sign>
    <Endianess>BigEndian</Endianess>
  </IntReg>
  <IntSwissKnife Name="WidthMax" NameSpace="Standard">
    <pVariable Name="B">BinningHorizontal</pVariable>
    <Formula>2048 / B</Formula>
  </IntSwissKnife>
  <Integer Name="Height" NameSpace="Standard">
    <pValue>HeightReg</pValue>
    <Min>1</Min>
    <Max>1536</Max>
  </Integer>
  <IntReg Name="HeightReg" NameSpace="Custom">
    <Address>0x104</Address>
    <Length>4</Length>
    <AccessMode>RW</AccessMode>
    <pPort>Device</pPort>
    <Cachable>NoCache</Cachable>
    <Sign>Unsigned</Sign>
    <Endianess>BigEndian</Endianess>
  </IntReg>
  <Enumeration Name="PixelFormat" NameSpace="Standard">
    <EnumEntry Name="Mono8" NameSpace="Standard"><Value>17301505</Value></EnumEntry>
    <EnumEntry Name="Mono12p" NameSpace="Standard"><Value>17563719</Value></EnumEntry>
    <EnumEntry Name="Mono16" NameSpace="Standard"><Value>17825799</Value></EnumEntry>
    <pValue>PixelFormatReg</pValue>
  </Enumeration>
  <IntReg Name="PixelFormatReg" NameSpace="Custom">
    <Address>0x108</Address>
    <Length>4</Length>
    <AccessMode>RW</AccessMode>
    <pPort>Device</pPort>
    <Cachable>NoCache</Cachable>
    <Sign>Unsigned</Sign>
    <Endianess>BigEndian</Endianess>
  </IntReg>
  <Integer Name="BinningHorizontal" NameSpace="Standard">
    <pValue>BinningReg</pValue>
    <Min>1</Min>
    <Max>4</Max>
  </Integer>
  <IntReg Name="BinningReg" NameSpace="Custom">
    <Address>0x10C</Address>
    <Length>4</Length>
    <AccessMode>RW</AccessMode>
    <pPort>Device</pPort>
    <Cachable>NoCache</Cachable>
    <Sign>Unsigned</Sign>
    <Endianess>BigEndian</Endianess>
  </IntReg>

  <!-- an IntConverter: the width in sensor pixels, written back through the binning -->
  <IntConverter Name="BinnedWidth" NameSpace="Custom">
    <pVariable Name="B">BinningHorizontal</pVariable>
    <FormulaTo>FROM / B</FormulaTo>
    <FormulaFrom>TO * B</FormulaFrom>
    <pValue>WidthValue</pValue>
    <Slope>Increasing</Slope>
  </IntConverter>

  <!-- bytes per frame: a conditional formula over the format's code -->
  <IntSwissKnife Name="PayloadSize" NameSpace="Standard">
    <pVariable Name="W">Width</pVariable>
    <pVariable Name="H">Height</pVariable>
    <pVariable Name="F">PixelFormatReg</pVariable>
    <Formula>(F = 17301505) ? W * H : ((F = 17563719) ? (W * H * 3 + 1) / 2 : W * H * 2)</Formula>
  </IntSwissKnife>

  <!-- a Converter: exposure in µs from a tick register (20 µs per tick, 15 µs offset) -->
  <Float Name="ExposureTime" NameSpace="Standard">
    <pValue>ExposureTimeConverter</pValue>
    <Min>35</Min>
    <Max>1000015</Max>
    <Unit>us</Unit>
  </Float>
  <Converter Name="ExposureTimeConverter" NameSpace="Custom">
    <FormulaTo>(FROM - 15) / 20</FormulaTo>
    <FormulaFrom>TO * 20 + 15</FormulaFrom>
    <pValue>ExposureTicks</pValue>
    <Slope>Increasing</Slope>
  </Converter>
  <IntReg Name="ExposureTicks" NameSpace="Custom">
    <Address>0x110</Address>
    <Length>4</Length>
    <AccessMode>RW</AccessMode>
    <pPort>Device</pPort>
    <Cachable>NoCache</Cachable>
    <Sign>Unsigned</Sign>
    <Endianess>BigEndian</Endianess>
  </IntReg>

  <!-- a SwissKnife: the fastest frame rate the exposure and the readout allow (not "E":
       that is Euler's number in a formula) -->
  <SwissKnife Name="AcquisitionFrameRateMax" NameSpace="Standard">
    <pVariable Name="EXPOSURE">ExposureTime</pVariable>
    <pVariable Name="H">Height</pVariable>
    <Formula>1000000 / (EXPOSURE + H * 10)</Formula>
    <Unit>Hz</Unit>
  </SwissKnife>

  <!-- a little-endian float register -->
  <Float Name="Gain" NameSpace="Standard">
    <pValue>GainReg</pValue>
    <Min>0</Min>
    <Max>24</Max>
    <Unit>dB</Unit>
  </Float>
  <FloatReg Name="GainReg" NameSpace="Custom">
    <Address>0x120</Address>
    <Length>4</Length>
    <AccessMode>RW</AccessMode>
    <pPort>Device</pPort>
    <Cachable>NoCache</Cachable>
    <Endianess>LittleEndian</Endianess>
  </FloatReg>

  <!-- an 8-byte register -->
  <Integer Name="Timestamp" NameSpace="Standard">
    <pValue>TimestampReg</pValue>
  </Integer>
  <IntReg Name="TimestampReg" NameSpace="Custom">
    <Address>0x118</Address>
    <Length>8</Length>
    <AccessMode>RO</AccessMode>
    <pPort>Device</pPort>
    <Cachable>NoCache</Cachable>
    <Sign>Unsigned</Sign>
    <Endianess>BigEndian</Endianess>
  </IntReg>

  <!-- a register whose address the camera gives in another register (pAddress) -->
  <Integer Name="UserID" NameSpace="Custom">
    <pValue>UserIDReg</pValue>
  </Integer>
  <IntReg Name="UserIDReg" NameSpace="Custom">
    <pAddress>UserBlockAddress</pAddress>
    <Length>4</Length>
    <AccessMode>RW</AccessMode>
    <pPort>Device</pPort>
    <Cachable>NoCache</Cachable>
    <Sign>Unsigned</Sign>
    <Endianess>BigEndian</Endianess>
  </IntReg>
  <IntReg Name="UserBlockAddress" NameSpace="Custom">
    <Address>0x200</Address>
    <Length>4</Length>
    <AccessMode>RO</AccessMode>
    <pPort>Device</pPort>
    <Cachable>NoCache</Cachable>
    <Sign>Unsigned</Sign>
    <Endianess>BigEndian</Endianess>
  </IntReg>

  <Port Name="Device" NameSpace="Standard"/>
</RegisterDescription>
